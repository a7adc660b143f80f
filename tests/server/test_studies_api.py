"""Studies and tunes over REST and the websocket (server.api.studies, server.studies).

Real apps, real spawned engine processes, real SQLite. The studies are tiny (demo-sinusoid,
a few simulated seconds a sample) so each test takes seconds; most of that is the engine's
start (a spawned process loading the compiled simulation).
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
from pathlib import Path

import psutil
import pytest
from starlette.testclient import WebSocketDenialResponse

from server.app import create_app
from server.studies import StudyService
from studies.runner import results_header
from studies.spec import Study
from studies.store import StudyStore

from .conftest import ADMIN, ADMIN_TOKEN, KeepingClient, PeerFromHeader, from_peer, test_settings, wait_for

pytestmark = pytest.mark.timeout(180)

#: a 2 x 2 grid of 5 s runs: 4 samples
GRID = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 5}},
    "axes": {"disturbance.speed": {"grid": [0.0, 0.2]}, "vehicle.mass_scale.0": {"grid": [0.8, 1.2]}},
    "samples": 1,
    "seed": 1,
}


def long_study(n: int = 20, duration: float = 100.0, seed: int = 0) -> dict:
    """A study that runs for some seconds (n samples of ``duration`` s), to be cancelled."""
    return {
        "base": {"preset": "demo-sinusoid", "set": {"duration": duration}},
        "axes": {"disturbance.speed": {"uniform": [0.0, 0.3]}},
        "samples": n,
        "seed": seed,
    }


def settings(data_dir: Path, **overrides):
    base = dict(workers=1, warmup=False, max_study_samples=100, max_tune_trials=10, max_concurrent_studies=1)
    base.update(overrides)
    return test_settings(data_dir, **base)


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    with KeepingClient(create_app(settings(tmp_path_factory.mktemp("studies")))) as client:
        yield client


#: the control token of every study and tune the tests created, by id
TOKENS: dict[str, str] = {}


@pytest.fixture
def client(app_client):
    yield app_client
    # leave nothing running for the next test (with the tokens the tests kept: the server of
    # these tests is open on loopback, without a token, so nobody is its admin)
    for kind in ("studies", "tunes"):
        for v in app_client.get(f"/api/{kind}").json()["data"]:
            if v["status"] == "running":
                cancel(app_client, kind, v["id"], TOKENS.get(v["id"]))
    wait_for(lambda: not app_client.app.state.studies.jobs, 60, 0.05, "every study to stop")


def post(client, path: str, body: dict, **kwargs):
    r = client.post(path, json=body, **kwargs)
    if r.status_code in (200, 201):
        TOKENS[r.json()["id"]] = r.json()["control_token"]
    return r


def cancel(client, kind: str, job_id: str, token: str | None = None):
    headers = {"X-Run-Token": token} if token else {}
    return client.post(f"/api/{kind}/{job_id}/cancel", headers=headers)


def wait_study(client, sid: str, statuses=("finished",), timeout: float = 120.0) -> dict:
    def done():
        v = client.get(f"/api/studies/{sid}").json()
        return v if v["status"] in statuses else None

    return wait_for(done, timeout, 0.05, f"study {sid} to be {'/'.join(statuses)}")


def messages(ws) -> list[dict]:
    """Every message up to and including the final status."""
    out = []
    while True:
        m = json.loads(ws.receive_text())
        out.append(m)
        if m["type"] == "status" and m.get("final"):
            return out


# --- checking -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("axes", "loc", "words"),
    [
        (
            {"disturbance.speed": {"grid": [0.0, -0.5]}},
            ["body", "axes", "disturbance.speed", "grid", 1],
            "greater than or equal to 0",
        ),
        (
            {"disturbance.sped": {"grid": [0.0]}},
            ["body", "axes", "disturbance.sped", "grid", 0],
            "no such field",
        ),
        ({"vehicle.mass_scale.0": {"uniform": [1.3, 0.7]}}, ["body", "axes", "vehicle.mass_scale.0"], "lo"),
    ],
)
def test_a_bad_spec_is_a_422_naming_the_field(client, axes, loc, words):
    r = client.post("/api/studies", json={**GRID, "axes": axes})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(d["loc"][: len(loc)] == loc and words in d["msg"] for d in detail), detail
    assert not client.app.state.studies.jobs  # nothing started


def test_an_unknown_preset_is_a_422_naming_base_preset(client):
    r = client.post("/api/studies", json={**GRID, "base": {"preset": "nope"}})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "base", "preset"]
    assert "no preset named 'nope'" in r.json()["detail"][0]["msg"]


def test_limits_on_samples_and_trials_are_422s_naming_the_field(client):
    too_many = {**GRID, "axes": {"disturbance.speed": {"grid": [0.1] * 101}}}
    r = client.post("/api/studies", json=too_many)
    assert r.status_code == 422
    [d] = r.json()["detail"]
    assert d["loc"] == ["body", "samples"] and "at most 100 (max_study_samples)" in d["msg"]
    r = client.post("/api/tunes", json={**TUNE, "trials": 11})
    assert r.status_code == 422
    [d] = r.json()["detail"]
    assert d["loc"] == ["body", "trials"] and "max_tune_trials" in d["msg"]


def test_openapi_documents_the_study_and_tune_endpoints(client):
    spec = client.get("/openapi.json").json()
    assert {
        "/api/studies",
        "/api/studies/{study_id}",
        "/api/studies/{study_id}/results",
        "/api/studies/{study_id}/cancel",
        "/api/studies/{study_id}/resume",
        "/api/tunes",
        "/api/tunes/{tune_id}",
        "/api/tunes/{tune_id}/best",
        "/api/tunes/{tune_id}/cancel",
    } <= set(spec["paths"])
    assert {"Study", "TuneSpec", "StudyView", "StudyCreated", "TuneView"} <= set(
        spec["components"]["schemas"]
    )
    tags = {t["name"]: t["description"] for t in spec["tags"]}
    assert "Wilson" in tags["studies"] and "TPE" in tags["tunes"]
    csv_doc = spec["paths"]["/api/studies/{study_id}/results"]["get"]["responses"]["200"]["content"]
    assert "text/csv" in csv_doc


# --- a study, start to end ---------------------------------------------------------------------


def test_a_small_study_streams_each_sample_then_finishes_with_its_table(client):
    r = post(client, "/api/studies", GRID)
    assert r.status_code == 201, r.text
    created = r.json()
    sid = created["id"]
    assert created["id"] == Study.model_validate(GRID).id  # the spec's digest: the CLI's id
    assert created["status"] == "running" and created["total"] == 4 and not created["resumed"]
    assert r.headers["location"] == f"/api/studies/{sid}"
    with client.websocket_connect(created["links"]["ws"]) as ws:
        msgs = messages(ws)
    hello, samples, final = msgs[0], msgs[1:-1], msgs[-1]
    assert hello["type"] == "hello" and hello["id"] == sid
    # one message per sample stored after the hello, each with its values and key KPIs
    assert [m["type"] for m in samples] == ["sample"] * (4 - hello["stored"])
    assert sorted(m["stored"] for m in samples) == list(range(hello["stored"] + 1, 5))
    for m in samples:
        assert set(m["values"]) == {"disturbance.speed", "vehicle.mass_scale.0"}
        assert m["kpis"]["status"] == "finished" and m["total"] == 4
        assert isinstance(m["kpis"]["held"], bool) and m["kpis"]["min_funnel_margin"] is not None
    assert final["status"] == "finished" and final["stored"] == 4

    view = client.get(f"/api/studies/{sid}").json()
    assert view["status"] == "finished" and view["stored"] == view["total"] == 4
    s = view["summary"]
    assert s["samples"] == 4 and 0 <= s["held"] <= 4
    lo, hi = s["fraction_held_ci95"]
    assert lo <= s["fraction_held"] <= hi  # the Wilson interval holds the estimate
    assert set(s["kpis"]["iae_norm"]) >= {"n", "min", "q05", "q50", "q95", "max"}
    assert f"held in {s['held']} of 4 samples" in s["text"]
    assert sid in [v["id"] for v in client.get("/api/studies").json()["data"]]

    table = client.get(f"/api/studies/{sid}/results").json()
    study = Study.model_validate(GRID)
    assert table["columns"] == results_header(study) and table["count"] == 4
    assert [row[0] for row in table["rows"]] == [0, 1, 2, 3]
    # grid order: the last axis fastest
    assert [row[1:3] for row in table["rows"]] == [[0.0, 0.8], [0.0, 1.2], [0.2, 0.8], [0.2, 1.2]]

    for kwargs in ({"params": {"format": "csv"}}, {"headers": {"Accept": "text/csv"}}):
        r = client.get(f"/api/studies/{sid}/results", **kwargs)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        rows = list(csv.reader(io.StringIO(r.text)))
        assert rows[0] == results_header(study)  # the CLI's columns, via write_results_csv
        assert len(rows) == 1 + 4

    sc = client.get(f"/api/studies/{sid}/samples/3/scenario").json()
    assert sc["disturbance"]["speed"] == 0.2 and sc["vehicle"]["mass_scale"][0] == 1.2
    # the same spec again: complete already, returned as it is
    again = post(client, "/api/studies", GRID)
    assert again.status_code == 200 and again.json()["resumed"] and again.json()["status"] == "finished"


def test_a_finished_study_streams_hello_then_its_final_status(client):
    sid = post(client, "/api/studies", GRID).json()["id"]
    wait_study(client, sid)
    with client.websocket_connect(f"/ws/studies/{sid}") as ws:
        msgs = messages(ws)
    assert [m["type"] for m in msgs] == ["hello", "status"] and msgs[-1]["status"] == "finished"


def test_an_unknown_study_is_a_404_and_its_stream_says_not_found(client):
    assert client.get("/api/studies/0123456789ab").status_code == 404
    assert client.post("/api/studies/0123456789ab/cancel").status_code == 404
    with client.websocket_connect("/ws/studies/0123456789ab") as ws:
        m = json.loads(ws.receive_text())
    assert m["type"] == "error" and m["code"] == "not_found"


# --- control ----------------------------------------------------------------------------


def test_cancel_needs_the_control_token_then_the_study_resumes(client):
    spec = long_study()
    r = post(client, "/api/studies", spec)
    sid, token = r.json()["id"], r.json()["control_token"]
    assert cancel(client, "studies", sid).status_code == 403
    assert "control_token" in cancel(client, "studies", sid).json()["detail"]
    assert cancel(client, "studies", sid, "not-the-token").status_code == 403
    assert client.delete(f"/api/studies/{sid}").status_code == 403
    with client.websocket_connect(f"/ws/studies/{sid}") as ws:  # a watcher without the token
        assert json.loads(ws.receive_text())["type"] == "hello"
        ws.send_text(json.dumps({"type": "cancel"}))
        m = json.loads(ws.receive_text())
        while m["type"] == "sample":
            m = json.loads(ws.receive_text())
    assert m["type"] == "error" and m["code"] == "forbidden"
    r = cancel(client, "studies", sid, token)
    assert r.status_code == 200, r.text
    view = r.json()
    assert view["status"] == "cancelled" and view["stored"] < view["total"]
    assert cancel(client, "studies", sid, token).status_code == 409  # not running now
    # resume by id (its token): only the missing samples run, and it finishes
    r = client.post(f"/api/studies/{sid}/resume", headers={"X-Run-Token": token})
    assert r.status_code == 200 and r.json()["status"] == "running"
    done = wait_study(client, sid)
    assert done["stored"] == done["total"] == 20
    with StudyStore(client.app.state.settings.study_database_path) as store:
        assert sorted(store.done(sid)) == list(range(20))  # each sample once


def test_an_ended_study_is_deleted_with_its_samples_and_a_running_one_cancelled(client):
    """Issue 25 item 6: studies could not be deleted (DELETE only cancelled), so the study
    database grew without bound."""
    spec = long_study(seed=25)  # a spec of its own: not one another test has completed
    r = post(client, "/api/studies", spec)
    sid, token = r.json()["id"], r.json()["control_token"]
    mine = {"X-Run-Token": token}
    r = client.delete(f"/api/studies/{sid}", headers=mine)  # running: cancelled, kept
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    with StudyStore(client.app.state.settings.study_database_path) as store:
        assert sid in store.ids()
    assert client.delete(f"/api/studies/{sid}").status_code == 403  # its token, still
    r = client.delete(f"/api/studies/{sid}", headers=mine)  # ended: deleted with its samples
    assert r.status_code == 204, r.text
    with StudyStore(client.app.state.settings.study_database_path) as store:
        assert sid not in store.ids() and store.count(sid) == 0
    assert client.get(f"/api/studies/{sid}").status_code == 404
    assert sid not in [v["id"] for v in client.get("/api/studies").json()["data"]]
    assert client.delete(f"/api/studies/{sid}", headers=mine).status_code in (403, 404)


def _next_error(ws) -> dict:
    """The next ``error`` past the samples, or ``{"type": "_closed"}`` if the server closed."""
    while True:
        m = ws.receive()
        if m["type"] == "websocket.close":
            return {"type": "_closed", "code": m.get("code")}
        msg = json.loads(m["text"])
        if msg["type"] not in ("sample", "trial"):
            return msg


def _said(err: dict) -> str:
    """An error's message and its details, as one text."""
    return " ".join([err.get("message", ""), *err.get("errors", [])])


#: [text, code, words in the error]: each refused, and the socket reads on
BAD_STREAM_MESSAGES = [
    ("[" * 1000 + "]" * 1000, "invalid_message", "nested too deeply"),
    ("[" * 60_000, "invalid_message", "nested too deeply"),  # within the size limit
    ('{"a":' * 1000 + "1" + "}" * 1000, "invalid_message", "nested too deeply"),
    ("not json", "invalid_message", "not JSON"),
    ('{"type": "pause"}', "invalid_message", 'send {"type": "cancel"}'),
    ('{"type": "cancel", "pad": "' + "x" * 70_000 + '"}', "message_too_large", "at most 65536 bytes"),
]


def test_a_study_stream_refuses_bad_messages_and_still_answers_a_cancel(client):
    """Before: a JSON nested 1000 deep raised RecursionError in the stream's reader (not a
    ValueError), which ended the socket with 1000 and no error; a text over
    max_ws_message_bytes was parsed anyway; a binary frame got 'send {"type": "cancel"}'."""
    r = post(client, "/api/studies", long_study(seed=11))
    sid, token = r.json()["id"], r.json()["control_token"]
    with client.websocket_connect(f"/ws/studies/{sid}?run_token={token}") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        for text, code, words in BAD_STREAM_MESSAGES:
            ws.send_text(text)
            err = _next_error(ws)
            assert err["type"] == "error" and err["code"] == code, (text[:40], err)
            assert err["id"] == sid and words in _said(err), (text[:40], err)
        ws.send_bytes(b'{"type": "cancel"}')
        err = _next_error(ws)
        assert err["code"] == "invalid_message", err
        assert err["message"] == "messages are JSON text, not binary (got 18 bytes)", err
        ws.send_text(json.dumps({"type": "cancel"}))  # the reader is alive: the study stops
        msgs = messages(ws)
    assert msgs[-1]["status"] == "cancelled", msgs[-1]
    assert client.get(f"/api/studies/{sid}").json()["status"] == "cancelled"


def test_a_tune_stream_refuses_deep_json_and_still_answers_a_cancel(client):
    r = post(client, "/api/tunes", {**TUNE, "trials": 10, "scenarios": [{"preset": "demo-sinusoid"}]})
    tid, token = r.json()["id"], r.json()["control_token"]
    with client.websocket_connect(f"/ws/tunes/{tid}?run_token={token}") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        ws.send_text("[" * 1000 + "]" * 1000)
        err = _next_error(ws)
        assert err["type"] == "error" and err["code"] == "invalid_message", err
        assert "nested too deeply" in _said(err), err
        ws.send_text(json.dumps({"type": "cancel"}))
        msgs = messages(ws)
    assert msgs[-1]["status"] == "cancelled", msgs[-1]


def test_concurrent_studies_are_refused_with_429_and_retry_after(client):
    r = post(client, "/api/studies", long_study(seed=1))
    assert r.status_code == 201
    r2 = client.post("/api/studies", json=long_study(seed=2))
    assert r2.status_code == 429
    assert r2.json()["limit"] == "max_concurrent_studies" and int(r2.headers["retry-after"]) >= 1
    assert client.post("/api/tunes", json=TUNE).status_code == 429  # tunes count too
    # the same spec while it runs: a conflict, not a second copy
    assert client.post("/api/studies", json=long_study(seed=1)).status_code == 409
    assert cancel(client, "studies", r.json()["id"], r.json()["control_token"]).status_code == 200


def test_one_client_may_run_max_studies_per_client(tmp_path):
    s = settings(tmp_path, max_concurrent_studies=2, max_studies_per_client=1)
    with KeepingClient(PeerFromHeader(create_app(s))) as c:
        a = post(c, "/api/studies", long_study(seed=3))
        assert a.status_code == 201
        r = c.post("/api/studies", json=long_study(seed=4))
        assert r.status_code == 429 and r.json()["limit"] == "max_studies_per_client"
        # a bearer token an open server did not issue names no one: still the same client
        made_up = {"Authorization": "Bearer another-client-name"}
        r = c.post("/api/studies", json=long_study(seed=4), headers=made_up)
        assert r.status_code == 429 and r.json()["limit"] == "max_studies_per_client"
        b = post(c, "/api/studies", long_study(seed=4), headers=from_peer("10.0.0.2"))  # another address
        assert b.status_code == 201
        r = c.post("/api/studies", json=long_study(seed=5), headers=from_peer("10.0.0.3"))
        assert r.status_code == 429 and r.json()["limit"] == "max_concurrent_studies"
        for x in (a, b):
            assert cancel(c, "studies", x.json()["id"], x.json()["control_token"]).status_code == 200


def test_streams_and_state_changes_from_another_origin_are_refused(client):
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect("/ws/studies/0123456789ab", headers={"origin": "http://evil.example"}):
            pass
    assert denied.value.status_code == 403
    r = client.post("/api/studies", json=GRID, headers={"origin": "http://evil.example"})
    assert r.status_code == 403 and "origin" in r.json()["detail"]
    assert (
        client.post(
            "/api/studies", content=json.dumps(GRID), headers={"content-type": "text/plain"}
        ).status_code
        == 415
    )


def test_with_a_server_token_studies_need_it_and_the_admin_may_cancel_any(tmp_path):
    with KeepingClient(create_app(settings(tmp_path, token=ADMIN_TOKEN))) as c:
        assert c.get("/api/studies").status_code == 401
        assert c.post("/api/studies", json=GRID).status_code == 401
        r = c.post("/api/studies", json=long_study(seed=6), headers=ADMIN)
        assert r.status_code == 201
        # the server token is the admin's (no admin_token): it cancels without the control token
        r = c.post(f"/api/studies/{r.json()['id']}/cancel", headers=ADMIN)
        assert r.status_code == 200 and r.json()["status"] == "cancelled"


# --- tuning -------------------------------------------------------------------------------

TUNE = {
    "scenarios": [{"preset": "demo-sinusoid", "set": {"duration": 3}}],
    "params": {"controller.gains.K2": {"low": 20, "high": 200, "log": True}},
    "objective": "iae_norm",
    "trials": 3,
    "seed": 0,
}


def test_a_tune_streams_its_trials_and_serves_a_best_scenario_runs_accept(client):
    r = post(client, "/api/tunes", TUNE)
    assert r.status_code == 201, r.text
    tid = r.json()["id"]
    assert r.json()["trials_total"] == 3
    with client.websocket_connect(f"/ws/tunes/{tid}") as ws:
        msgs = messages(ws)
    hello, trials, final = msgs[0], msgs[1:-1], msgs[-1]
    assert hello["type"] == "hello"
    assert [m["trial"] for m in trials] == list(range(hello["trials_done"], 3))
    assert all(20 <= m["params"]["controller.gains.K2"] <= 200 for m in trials)
    # the best so far never rises
    bests = [m["best"] for m in final["trials"] if m["best"] is not None]
    assert bests == sorted(bests, reverse=True)
    assert final["status"] == "finished" and final["trials_done"] == 3
    view = client.get(f"/api/tunes/{tid}").json()
    assert view["best"] is not None and view["best"]["feasible"]
    assert view["best"]["objective"] == min(t["objective"] for t in view["trials"] if t["feasible"])
    best = client.get(f"/api/tunes/{tid}/best")
    assert best.status_code == 200
    sc = best.json()
    assert sc["controller"]["gains"]["K2"] == view["best"]["params"]["controller.gains.K2"]
    assert sc["name"].startswith("tuned-")
    run = client.post("/api/runs", json=sc)  # a bare Scenario: POST /api/runs takes it as it is
    assert run.status_code == 201, run.text
    assert client.delete(f"/api/runs/{run.json()['id']}").status_code in (200, 204)
    assert tid in [t["id"] for t in client.get("/api/tunes").json()["data"]]


def test_a_tune_is_cancelled_with_its_token_only(client):
    r = post(client, "/api/tunes", {**TUNE, "trials": 10, "scenarios": [{"preset": "demo-sinusoid"}]})
    tid, token = r.json()["id"], r.json()["control_token"]
    assert cancel(client, "tunes", tid).status_code == 403
    r = cancel(client, "tunes", tid, token)
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert r.json()["trials_done"] < 10


# --- engines ---------------------------------------------------------------------------------


def _table(client, sid: str) -> list[list]:
    t = client.get(f"/api/studies/{sid}/results").json()
    keep = [i for i, c in enumerate(t["columns"]) if "wall" not in c]
    return [[row[i] for i in keep] for row in t["rows"]]


def test_with_a_dask_scheduler_the_study_runs_there_with_the_local_engines_results(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        s = settings(tmp_path / "dask", dask_scheduler=cluster.scheduler_address)
        with KeepingClient(create_app(s)) as c:
            sid = post(c, "/api/studies", GRID).json()["id"]
            view = wait_study(c, sid, ("finished", "failed"))
            assert view["status"] == "finished", view["error"]
            on_dask = _table(c, sid)
    with KeepingClient(create_app(settings(tmp_path / "local"))) as c:
        sid = post(c, "/api/studies", GRID).json()["id"]
        wait_study(c, sid)
        assert _table(c, sid) == on_dask  # bit for bit, but the wall times


# --- shutdown and restart ------------------------------------------------------------------


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_shutdown_stops_the_engines_and_a_restart_resumes_the_study(tmp_path):
    spec = long_study(seed=9)
    with KeepingClient(create_app(settings(tmp_path))) as c:
        r = post(c, "/api/studies", spec)
        sid = r.json()["id"]
        service = c.app.state.studies
        pids = wait_for(lambda: service.engine_pids(sid), 60, 0.05, "the study's engine")
        assert all(psutil.pid_exists(p) for p in pids)
    # the app has stopped: no engine process is left
    assert all(_gone(p) for p in pids), pids
    with StudyStore(tmp_path / "studies.sqlite3") as store:
        assert store.info(sid)["status"] == "interrupted"
        stored = store.count(sid)
        store.set_status(sid, "running")  # as a crash (no clean shutdown) would leave it
    with KeepingClient(create_app(settings(tmp_path))) as c:
        view = c.get(f"/api/studies/{sid}").json()
        assert view["status"] == "interrupted" and view["stored"] == stored
        again = post(c, "/api/studies", spec)  # the same spec: resumed
        assert again.status_code == 201 and again.json()["resumed"]
        done = wait_study(c, sid)
        assert done["stored"] == 20


# --- the storage quota (issue 25 item 6: studies.sqlite3 grew to 67.9 MB past a 50 MB quota) ---


def _fill_study_store(data_dir: Path, mib: float) -> str:
    """A stored (ended) study of about ``mib`` MiB in the data directory's study store; its id."""
    data_dir.mkdir(parents=True, exist_ok=True)
    study = Study.model_validate(long_study(n=100, seed=99))
    pad = "x" * 4000
    with StudyStore(data_dir / "studies.sqlite3") as store:
        store.create(study)
        for i in range(int(mib * 2**20 / 4000)):
            store.add(study.id, i, {"pad": pad}, {})
        store.set_status(study.id, "interrupted")
    return study.id


def test_the_study_store_counts_in_the_storage_quota_and_refuses_at_it(tmp_path):
    old = _fill_study_store(tmp_path, 1.5)
    s = settings(tmp_path, token=ADMIN_TOKEN, max_storage_mb=1.0)
    with KeepingClient(create_app(s)) as c:
        r = c.post("/api/studies", json=long_study(seed=7), headers=ADMIN)
        assert r.status_code == 507, r.text
        body = r.json()
        assert body["limit"] == "max_storage_mb" and "the study store holds 1." in body["detail"], body
        # runs count it too: the quota is one for both stores
        r = c.post("/api/runs", json={"preset": "demo-sinusoid"}, headers=ADMIN)
        assert r.status_code == 507 and "the study store 1." in r.json()["detail"], r.text
        storage = c.get("/api/health", headers=ADMIN).json()["storage"]
        assert storage["study_bytes"] > storage["quota_bytes"] == 2**20, storage
        # deleting the old study frees the room
        assert c.delete(f"/api/studies/{old}", headers=ADMIN).status_code == 204
        r = post(c, "/api/studies", long_study(seed=7), headers=ADMIN)
        assert r.status_code == 201, r.text
        assert c.post(f"/api/studies/{r.json()['id']}/cancel", headers=ADMIN).status_code == 200


def test_under_retire_the_oldest_ended_study_makes_room(tmp_path):
    old = _fill_study_store(tmp_path, 1.5)
    s = settings(tmp_path, token=ADMIN_TOKEN, max_storage_mb=1.0, storage_policy="retire")
    with KeepingClient(create_app(s)) as c:
        r = post(c, "/api/studies", long_study(seed=8), headers=ADMIN)
        assert r.status_code == 201, r.text
        assert c.get(f"/api/studies/{old}", headers=ADMIN).status_code == 404
        assert c.post(f"/api/studies/{r.json()['id']}/cancel", headers=ADMIN).status_code == 200


def test_the_study_store_is_measured_in_a_data_dir_whose_name_has_uri_characters(tmp_path):
    # its pages are read through a read-only SQLite URI: a '?' or '#' in the path would end it
    data = tmp_path / "a?b#c%d"
    _fill_study_store(data, 0.2)
    service = StudyService(settings(data))
    asyncio.run(service.start())
    assert service.used_bytes > 0.2 * 2**20
