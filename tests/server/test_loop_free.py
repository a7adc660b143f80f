"""Work that grows with what is stored runs off the event loop, which answers health,
controls and frames for everyone (issue 20: a listing of the room's 160 runs held the loop
for 170 ms of CPU while 50 runs streamed)."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import pytest

import server.api.runs as runs_api
import server.service as service_module
from server.app import create_app

from .conftest import KeepingClient, start, test_settings, wait_status

pytestmark = pytest.mark.timeout(120)


def on_loop() -> bool:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True


def test_the_run_history_is_built_and_serialised_off_the_event_loop(client, monkeypatch):
    for _ in range(3):
        run = start(client, overrides={"duration": 0.2}, speed="max")
        wait_status(client, run["id"], ("finished", "failed"))
    where: dict[str, list[bool]] = {"views": [], "public": []}
    stored_view, public = service_module.stored_view, runs_api.public

    def spy_view(*args):
        where["views"].append(on_loop())
        return stored_view(*args)

    def spy_public(*args):
        where["public"].append(on_loop())
        return public(*args)

    monkeypatch.setattr(service_module, "stored_view", spy_view)
    monkeypatch.setattr(runs_api, "public", spy_public)
    r = client.get("/api/runs?limit=500")
    assert r.status_code == 200 and len(r.json()["data"]) >= 3
    assert r.headers["content-type"] == "application/json"
    # every stored run's view, and every public model of the page, was made on a thread
    assert len(where["views"]) >= 3 and not any(where["views"])
    assert len(where["public"]) == len(r.json()["data"]) and not any(where["public"])


def test_a_study_spec_is_counted_before_its_values_and_its_values_are_checked_off_the_loop(
    client, monkeypatch
):
    """Issue 25 item 2: a 120 KB spec (one grid axis of 10,000 values, samples 3) was
    refused only after ~1.1 s on the loop, every value checked before the sample count; and
    the refusal quoted 100,000 under loc ["body"] where the server's limit is 20,000."""
    from studies.spec import Study

    big = {
        "base": {"preset": "demo-sinusoid"},
        "axes": {"controller.gains.K2": {"grid": list(range(1, 10_001))}},
    }
    calls: list[bool] = []
    check = Study.check_values

    def spy(self):
        calls.append(on_loop())
        return check(self)

    monkeypatch.setattr(Study, "check_values", spy)
    r = client.post("/api/studies", json={**big, "samples": 3})
    assert r.status_code == 422, r.text
    (item,) = r.json()["detail"]
    limit = client.app.state.settings.max_study_samples
    assert item["loc"] == ["body", "samples"], item
    assert f"{limit:,}" in item["msg"] and "max_study_samples" in item["msg"] and "30,000" in item["msg"], (
        item
    )
    assert calls == []  # refused on its count: no value was looked at
    # a spec within the count: its values are checked, by a checker process; a bad one is named
    bad = {
        "base": {"preset": "demo-sinusoid", "set": {"duration": 0.1}},
        "axes": {"controller.gains.K2": {"grid": [50, -1]}},
    }
    r = client.post("/api/studies", json=bad)
    assert r.status_code == 422, r.text
    assert any(
        d["loc"][:5] == ["body", "axes", "controller.gains.K2", "grid", 1] for d in r.json()["detail"]
    ), r.text
    # not by the server's interpreter (whose GIL the event loop needs): by a checker process,
    # kept for the next spec
    assert calls == []
    (checker,) = client.app.state.studies.checks.pids()
    assert checker != os.getpid() and Path(f"/proc/{checker}").exists()


def test_a_check_past_its_budget_is_stopped_its_process_gone_and_answered_422(tmp_path, monkeypatch):
    """Issue 25 item 2: a check past spec_check_budget_s was answered 422 while its thread
    ran on, holding the server's GIL, to its end. Now its checker process is killed, and gone,
    before the 422 is sent. (10,000 grid values take about a second to check; the budget is a
    millisecond.)"""
    from server.studies.checks import SpecChecks
    from studies.spec import Study

    running: list[bool] = []  # checks under way in this interpreter
    check = Study.check_values

    def spy(self):
        running.append(True)
        try:
            return check(self)
        finally:
            running.pop()

    monkeypatch.setattr(Study, "check_values", spy)
    started: list[int] = []  # the checker processes, by pid
    spawn = SpecChecks._spawn

    async def spy_spawn(self):
        checker = await spawn(self)
        started.append(checker.process.pid)
        return checker

    monkeypatch.setattr(SpecChecks, "_spawn", spy_spawn)
    settings = test_settings(tmp_path / "data", workers=1, warmup=False, spec_check_budget_s=0.001)
    spec = {
        "base": {"preset": "demo-sinusoid"},
        "axes": {"controller.gains.K2": {"grid": list(range(1, 10_001))}},
    }
    with KeepingClient(create_app(settings)) as client:
        r = client.post("/api/studies", json=spec)
        assert r.status_code == 422, r.text
        (item,) = r.json()["detail"]
        assert item["loc"] == ["body", "axes"] and "spec_check_budget_s" in item["msg"], item
        assert running == []  # nothing checks on here after the answer
        (pid,) = started
        assert not Path(f"/proc/{pid}").exists()  # its checker is gone, not just told to stop
        assert client.app.state.studies.checks.pids() == []
