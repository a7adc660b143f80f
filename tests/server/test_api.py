"""The REST API against a real app with real workers (starlette TestClient)."""

from __future__ import annotations

import csv
import io
import re

import numpy as np
import pytest

from server import __version__
from server.app import create_app
from sim_core.presets import preset_names
from sim_core.simulate import COLUMNS

from .conftest import DEMO, KeepingClient, start, test_settings, wait_for, wait_ready, wait_status

pytestmark = pytest.mark.timeout(120)


def test_health_reports_version_workers_and_runs(client):
    h = client.get("/api/health").json()
    assert h["version"] == __version__
    assert h["protocol"] == 1
    ready_after_s = h["workers"].pop("ready_after_s")
    assert h["workers"] == {"size": 2, "alive": 2, "ready": 2, "busy": 0}
    assert ready_after_s > 0  # seconds from the start until both were first ready
    assert h["runs"] == {"active": 0, "queued": 0}
    assert h["status"] == "ok" and h["ready"] is True


def test_presets_are_listed_and_served_as_full_scenarios(client):
    listed = client.get("/api/presets").json()
    assert [p["name"] for p in listed] == preset_names()
    sc = client.get(f"/api/presets/{DEMO}").json()
    assert sc["name"] == DEMO and sc["controller"]["gains"]["K2"] > 0
    assert {"vehicle", "reference", "disturbance", "funnel", "integrator"} <= set(sc)
    r = client.get("/api/presets/no-such-preset")
    assert r.status_code == 404 and "no preset named" in r.json()["detail"]


def test_openapi_documents_every_endpoint_and_the_schemas(client):
    spec = client.get("/openapi.json").json()
    paths = set(spec["paths"])
    assert {
        "/api/health",
        "/api/presets",
        "/api/presets/{name}",
        "/api/runs",
        "/api/runs/{run_id}",
        "/api/runs/{run_id}/gains",
        "/api/runs/{run_id}/pause",
        "/api/runs/{run_id}/resume",
        "/api/runs/{run_id}/data.csv",
        "/api/runs/{run_id}/data.json",
        "/api/compare",
    } <= paths
    assert {"RunCreate", "RunPublic", "RunsPublic", "Scenario", "GainsUpdate"} <= set(
        spec["components"]["schemas"]
    )
    docs = client.get("/docs")
    assert docs.status_code == 200
    # Swagger UI from the app itself, no CDN: every script and style the page names is served
    assert "cdn" not in docs.text.lower()
    for asset in re.findall(r'(?:src|href)="(/docs-assets/[^"]+)"', docs.text):
        assert client.get(asset).status_code == 200, asset
    assert len(re.findall(r'"/docs-assets/[^"]+"', docs.text)) >= 2


def test_a_run_from_a_preset_finishes_with_metrics_and_all_its_rows(client):
    r = client.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 3}, "speed": "max"})
    assert r.status_code == 201
    run = r.json()
    assert r.headers["location"] == f"/api/runs/{run['id']}"
    assert run["ws_url"] == f"ws://testserver/ws/runs/{run['id']}"
    assert run["status"] in ("queued", "running")
    done = wait_status(client, run["id"], "finished")
    assert done["reason"] is None and done["end_cause"] == "completed"
    assert done["metrics"]["iae_norm"] > 0
    base = f"/api/runs/{run['id']}"
    assert done["links"] == {
        "self": base,
        "ws": f"/ws/runs/{run['id']}",
        "data_csv": f"{base}/data.csv",
        "data_json": f"{base}/data.json",
    }
    assert done["group"] is None and done["group_members"] == []
    assert done["progress"]["fraction"] == 1.0 and done["progress"]["t"] == pytest.approx(3.0)
    # every recorded row is stored: 3 s at 100 Hz plus the initial row
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["rows"] == 301)
    assert done["scenario"]["duration"] == 3 and done["name"] == DEMO and done["law"] == "ppc"
    assert done["started"] and done["finished"] and done["created"] <= done["started"]


def test_a_diverging_run_ends_with_a_sentence_not_a_traceback(client):
    # the paper's printed gains: the sway mismatch reaches K2 at t = 21.76 s (README)
    run = start(client, preset="paper-case-2", speed="max")
    done = wait_status(client, run["id"], ("diverged", "finished"), 60)
    assert done["status"] == "diverged"
    assert "t = 21.76" in done["reason"] and "K2" in done["reason"]
    assert done["progress"]["t"] == pytest.approx(21.76, abs=0.01)
    assert done["metrics"] is not None  # what was recorded is measured and kept
    assert done["end_cause"] == "sway_mismatch"


def test_paper_case_1_ends_with_a_machine_readable_sway_mismatch(client):
    # the check of the layering issue: decided by the field, whatever the sentence says
    run = start(client, preset="paper-case-1", speed="max")
    assert run["end_cause"] is None  # live runs have none yet
    done = wait_status(client, run["id"], ("diverged", "finished"), 60)
    assert (done["status"], done["end_cause"]) == ("diverged", "sway_mismatch")
    assert done["progress"]["t"] == pytest.approx(24.259, abs=0.01)  # README, reproduction
    listed = client.get("/api/runs", params={"limit": 500}).json()["data"]
    assert next(r for r in listed if r["id"] == run["id"])["end_cause"] == "sway_mismatch"


def test_a_bare_scenario_is_accepted(client):
    sc = client.get(f"/api/presets/{DEMO}").json()
    sc["duration"] = 1.0
    sc["name"] = "bare"
    r = client.post("/api/runs", json=sc)
    assert r.status_code == 201, r.text
    done = wait_status(client, r.json()["id"], "finished", 60)
    assert done["name"] == "bare" and done["progress"]["speed"] == 1.0


def _scenario_with(client, path: str, value):
    sc = client.get(f"/api/presets/{DEMO}").json()
    node = sc
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return sc


@pytest.mark.parametrize(
    "case",
    [
        "duration-too-long",
        "bare-K2-negative",
        "override-out-of-range",
        "override-no-such-field",
        "wrong-type",
        "unknown-field",
        "unknown-preset",
        "preset-and-scenario",
        "server-row-limit",
        "speed-too-high",
        "frame-rate-too-high",
        "union-field",
        "funnel-cross-field",
        "start-outside-funnel",
        "bare-start-outside-funnel",
    ],
)
def test_invalid_scenarios_are_422s_naming_the_field_and_the_bound(client, case):
    body, loc, words = {
        "duration-too-long": (
            {"preset": DEMO, "overrides": {"duration": 5000}},
            ["body", "overrides", "duration"],
            ["3600", "5000"],
        ),
        "bare-K2-negative": (
            _scenario_with(client, "controller.gains.K2", -1.0),
            ["body", "controller", "gains", "K2"],
            ["greater than 0", "-1"],
        ),
        "override-out-of-range": (
            {"preset": DEMO, "overrides": {"controller.gains.T_d": 50}},
            ["body", "overrides", "controller.gains.T_d"],
            ["10", "50"],
        ),
        "override-no-such-field": (
            {"preset": DEMO, "overrides": {"controller.gains.K9": 1}},
            ["body", "overrides", "controller.gains.K9"],
            ["no such field"],
        ),
        "wrong-type": (_scenario_with(client, "duration", "long"), ["body", "duration"], ["number", "long"]),
        "unknown-field": (
            _scenario_with(client, "vehicle.m44", 3.0),
            ["body", "vehicle", "m44"],
            ["not permitted"],
        ),
        "unknown-preset": ({"preset": "nope"}, ["body", "preset"], ["no preset named", DEMO]),
        "preset-and-scenario": ({"preset": DEMO, "scenario": {}}, ["body"], ["exactly one"]),
        "server-row-limit": (
            {"preset": DEMO, "overrides": {"duration": 3600, "record_rate": 200}},
            ["body", "duration"],
            ["720000", "360000"],
        ),
        "speed-too-high": ({"preset": DEMO, "speed": 5000}, ["body", "speed"], ["1000"]),
        "frame-rate-too-high": ({"preset": DEMO, "frame_rate": 500}, ["body", "frame_rate"], ["120"]),
        "union-field": (
            _scenario_with(client, "reference", {"kind": "circle", "radius": -1}),
            ["body", "reference", "radius"],
            ["greater than 0"],
        ),
        "funnel-cross-field": (
            {"preset": DEMO, "overrides": {"funnel.x.ebar_inf": 5}},
            ["body", "overrides", "funnel.x"],
            ["ebar_inf", "ebar0"],
        ),
        # refused before it runs (it would end at t = 0), naming the axis and both numbers
        "start-outside-funnel": (
            {"preset": DEMO, "overrides": {"initial.eta": [50.0, 0.0, 0.0]}},
            ["body", "overrides", "initial.eta"],
            ["e_x = ", "outside its funnel", " < e_x < "],
        ),
        "bare-start-outside-funnel": (
            _scenario_with(client, "funnel.y.ebar0", 1.5),
            ["body", "initial", "eta"],
            ["e_y = 2 m", "outside its funnel", "< e_y < 1.5 m"],
        ),
    }[case]
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    items = r.json()["detail"]
    match = [i for i in items if i["loc"] == loc]
    assert match, items
    for w in words:
        assert w in match[0]["msg"], match[0]
    assert client.get("/api/health").json()["runs"] == {"active": 0, "queued": 0}


def test_malformed_json_is_a_422_not_a_crash(client):
    r = client.post("/api/runs", content=b'{"preset": "demo', headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][0] == "body"
    r = client.post("/api/runs", content=b"[1, 2]", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_request_bodies_are_bounded(client):
    r = client.post(
        "/api/runs", content=b"{" + b" " * 2_000_000 + b"}", headers={"content-type": "application/json"}
    )
    assert r.status_code == 413


def test_history_is_newest_first_and_paginated(client):
    ids = [start(client, overrides={"duration": 0.5}, speed="max")["id"] for _ in range(3)]
    for i in ids:
        wait_status(client, i, "finished")
    page = client.get("/api/runs", params={"limit": 2}).json()
    assert page["count"] >= 3 and page["limit"] == 2 and page["offset"] == 0
    assert [r["id"] for r in page["data"]] == ids[::-1][:2]
    nxt = client.get("/api/runs", params={"limit": 2, "offset": 2}).json()
    assert nxt["data"][0]["id"] == ids[0]
    created = [r["created"] for r in client.get("/api/runs", params={"limit": 500}).json()["data"]]
    assert created == sorted(created, reverse=True)
    assert client.get("/api/runs", params={"limit": 0}).status_code == 422


def test_csv_and_json_exports_have_the_cli_columns_and_the_recorded_rows(client):
    run = start(client, overrides={"duration": 2}, speed="max")
    wait_status(client, run["id"], "finished")
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["rows"] == 201)
    r = client.get(f"/api/runs/{run['id']}/data.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    meta = [line for line in r.text.splitlines() if line.startswith("#")]
    assert meta[:3] == ["# scenario: demo-sinusoid", "# law: ppc", "# changed: duration = 2 (preset: 250)"]
    table = list(csv.reader(line for line in io.StringIO(r.text) if not line.startswith("#")))
    assert tuple(table[0]) == COLUMNS
    values = np.array(table[1:], dtype=float)
    assert values.shape == (201, len(COLUMNS))
    np.testing.assert_allclose(values[:, 0], np.arange(201) / 100.0)
    js = client.get(f"/api/runs/{run['id']}/data.json").json()
    assert js["columns"] == list(COLUMNS) and js["rows"] == 201 and js["record_rate"] == 100.0
    for j, name in enumerate(COLUMNS):
        np.testing.assert_allclose(
            np.array(js["data"][name], dtype=float), values[:, j], rtol=1e-6, atol=1e-12
        )
    # the first row is the scenario's initial state
    x0, y0, psi0 = client.get(f"/api/presets/{DEMO}").json()["initial"]["eta"]
    assert (values[0, 1], values[0, 2], values[0, 3]) == (x0, y0, psi0)
    assert client.get("/api/runs/nope/data.csv").status_code == 404


def test_delete_cancels_a_live_run_then_deletes_it(client):
    run = start(client, overrides={"duration": 60}, speed=1)
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["t"] > 0.1)
    r = client.delete(f"/api/runs/{run['id']}")
    assert r.status_code == 200
    assert r.json()["status"] == "cancelled" and "cancelled at t =" in r.json()["reason"]
    # what was recorded until then is kept
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["rows"] > 0)
    assert client.get(f"/api/runs/{run['id']}/data.csv").text.count("\n") > 1
    r = client.delete(f"/api/runs/{run['id']}")
    assert r.status_code == 204
    assert client.get(f"/api/runs/{run['id']}").status_code == 404
    assert client.delete(f"/api/runs/{run['id']}").status_code == 404


def test_live_gain_change_pause_and_resume_over_rest(client):
    run = start(client, overrides={"duration": 60}, speed=1)
    rid = run["id"]
    wait_for(lambda: client.get(f"/api/runs/{rid}").json()["status"] == "running")
    r = client.post(f"/api/runs/{rid}/gains", json={"K2": 500, "K1": [0.2, 0.2, 0.3]})
    assert r.status_code == 200, r.text
    ev = r.json()["event"]
    assert r.json()["applied"] and ev["type"] == "set_gains" and ev["t"] >= 0
    assert ev["changes"] == {"K2": 500, "K1": [0.2, 0.2, 0.3]}
    assert ev["gains"]["K2"] == 500 and ev["gains"]["K3"] == [5.0, 1.0, 50.0, 1.0, 30.0]
    # refused: names the field and the bound; nothing is recorded
    r = client.post(f"/api/runs/{rid}/gains", json={"K2": -5})
    assert r.status_code == 422 and "K2" in str(r.json()["detail"]) and "greater than 0" in str(r.json())
    r = client.post(f"/api/runs/{rid}/gains", json={"T_d": 11})
    assert r.status_code == 422 and "less than or equal to 10" in str(r.json())
    assert client.post(f"/api/runs/{rid}/gains", json={}).status_code == 422
    assert client.post(f"/api/runs/{rid}/gains", json={"K9": 1}).status_code == 422

    r = client.post(f"/api/runs/{rid}/pause")
    assert r.status_code == 200 and r.json()["status"] == "paused"
    t_pause = r.json()["event"]["t"]
    assert t_pause >= ev["t"]
    assert client.post(f"/api/runs/{rid}/pause").status_code == 409
    r = client.post(f"/api/runs/{rid}/resume")
    assert r.status_code == 200 and r.json()["status"] == "running"
    assert r.json()["event"]["t"] == t_pause  # no simulated time passes while paused
    assert client.post(f"/api/runs/{rid}/resume").status_code == 409
    r = client.post(f"/api/runs/{rid}/speed", json={"speed": "max"})
    assert r.status_code == 200 and r.json()["event"]["speed"] == "max"
    done = wait_status(client, rid, "finished", 60)
    assert [e["type"] for e in done["events"]] == ["set_gains", "pause", "resume", "speed"]
    assert done["events"][0]["changes"]["K2"] == 500
    # a run that has ended takes no controls; an unknown one is a 404
    assert client.post(f"/api/runs/{rid}/pause").status_code == 409
    assert client.post("/api/runs/nope/pause").status_code == 404


def test_compare_refuses_a_start_only_the_comparison_law_accepts_with_a_422(client):
    # the comparison law may start outside the funnel, the paper's law may not: the pair is
    # refused naming the start, and nothing runs
    body = {"preset": "paper-case-1-com", "overrides": {"duration": 1, "initial.eta": [40.0, 0.0, 0.0]}}
    alone = client.post("/api/runs", json={**body, "speed": "max"})
    assert alone.status_code == 201, alone.text
    wait_status(client, alone.json()["id"], ("finished", "diverged"))
    r = client.post("/api/compare", json=body)
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    assert item["loc"] == ["body", "initial", "eta"] and "e_x = 40 m is outside its funnel" in item["msg"]


def test_compare_starts_both_laws_on_the_same_scenario(client):
    r = client.post("/api/compare", json={"preset": DEMO, "overrides": {"duration": 2}, "speed": "max"})
    assert r.status_code == 201, r.text
    pair = r.json()
    assert pair["ppc"]["law"] == "ppc" and pair["com"]["law"] == "com"
    assert pair["ppc"]["group"] == pair["com"]["group"] == pair["group"]
    members = [pair["ppc"]["id"], pair["com"]["id"]]
    assert pair["ppc"]["group_members"] == pair["com"]["group_members"] == members
    a = wait_status(client, pair["ppc"]["id"], ("finished", "diverged"))
    b = wait_status(client, pair["com"]["id"], ("finished", "diverged"))
    # the group is found from storage once both have ended, in the order they started
    wait_for(lambda: not client.app.state.service.lifecycle.runs)
    assert client.get(f"/api/runs/{members[1]}").json()["group_members"] == members
    sa, sb = dict(a["scenario"]), dict(b["scenario"])
    sa["controller"] = sb["controller"] = None
    assert sa == sb  # the same scenario but for the law
    assert a["metrics"]["iae_norm"] != b["metrics"]["iae_norm"]


@pytest.fixture(scope="module")
def one_run_per_worker(tmp_path_factory):
    """Two workers that host one run each (max_runs_per_worker = 1): the queue and its
    limits without the CPU figures (tests/server/test_room.py queues by CPU)."""
    settings = test_settings(tmp_path_factory.mktemp("one-per-worker"), max_runs_per_worker=1)
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        yield client


def test_runs_beyond_the_pool_queue_then_429_and_cancel_frees_a_worker_at_once(one_run_per_worker):
    client = one_run_per_worker
    slow = {"overrides": {"duration": 300}, "speed": 0.1}
    running = [start(client, **slow) for _ in range(2)]
    for r in running:
        wait_status(client, r["id"], "running")
    queued = [start(client, **slow) for _ in range(2)]
    assert all(q["status"] == "queued" for q in queued)
    h = client.get("/api/health").json()
    assert h["runs"] == {"active": 2, "queued": 2}
    r = client.post("/api/runs", json={"preset": DEMO})
    assert r.status_code == 429 and r.headers["retry-after"]
    assert "queued" in r.json()["detail"]
    assert client.post("/api/compare", json={"preset": DEMO}).status_code == 429
    # a queued run takes no controls yet; cancelling it never starts it
    assert client.post(f"/api/runs/{queued[1]['id']}/pause").status_code == 409
    c = client.delete(f"/api/runs/{queued[1]['id']}").json()
    assert c["status"] == "cancelled" and c["started"] is None and c["end_cause"] == "cancelled"
    # cancelling a running run frees its worker at once: the queued run starts
    assert client.delete(f"/api/runs/{running[0]['id']}").json()["status"] == "cancelled"
    wait_status(client, queued[0]["id"], "running", timeout=0.9)
