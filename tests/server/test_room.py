"""A room full of people: many live runs per worker, admission by CPU, the queue's place and
wait, a killed worker ending only the runs it hosted, and a run too costly to share ending
alone (real app, real workers)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from server.app import create_app

from .conftest import DEMO, KeepingClient, start, test_settings, wait_for, wait_ready, wait_status

pytestmark = pytest.mark.timeout(180)


def _data_rows(client, run_id: str) -> list[str]:
    text = client.get(f"/api/runs/{run_id}/data.csv").text
    return [line for line in text.splitlines() if not line.startswith("#")]


def test_many_paced_runs_share_two_workers_and_none_is_queued(client):
    runs = [start(client, overrides={"duration": 120}, speed=1) for _ in range(8)]
    assert all(r["status"] in ("running", "paused", "queued") for r in runs)
    for r in runs:
        wait_status(client, r["id"], "running")
    service = client.app.state.service
    pids = {service.worker_pid(r["id"]) for r in runs}
    assert len(pids) == 2  # spread over both workers, four each
    h = client.get("/api/health").json()
    assert h["runs"] == {"active": 8, "queued": 0}
    assert h["load"]["hosted"] == 8 and h["load"]["committed"] <= h["load"]["limit"]
    assert h["workers"]["busy"] == 2


def test_a_run_for_which_no_worker_has_cpu_queues_says_its_place_and_starts_when_cpu_frees(tmp_path):
    # one worker that may commit 0.05 cores: a demo at 40x commits about 0.2 (40 x its
    # ~4 ms of CPU per simulated second), so it runs alone and the next one waits for it
    settings = test_settings(tmp_path, workers=1, worker_load_limit=0.05)
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        first = start(client, overrides={"duration": 600}, speed=40)
        wait_status(client, first["id"], "running")
        second = start(client, overrides={"duration": 30}, speed=40)
        assert second["status"] == "queued"
        assert client.get(f"/api/runs/{second['id']}").json()["queue"]["position"] == 1
        # its wait is estimated soon after (one estimate per burst of creations): the first
        # run's end, 600 s at 40x, less what it has played
        view = wait_for(
            lambda: (
                (v := client.get(f"/api/runs/{second['id']}").json())["queue"]["wait_s"] is not None and v
            ),
            10,
            what="the queued run's wait",
        )
        assert view["queue"]["position"] == 1 and 0 < view["queue"]["wait_s"] <= 15.0
        with client.websocket_connect(f"/ws/runs/{second['id']}") as ws:
            assert json.loads(ws.receive_text())["type"] == "hello"
            # the queue tells its watchers (again every second while it waits)
            m = json.loads(ws.receive_text())
            while m["type"] != "status":
                m = json.loads(ws.receive_text())
            assert m["status"] == "queued" and m["queue_position"] == 1
            client.delete(f"/api/runs/{first['id']}")
            while not (m["type"] == "status" and m["status"] == "running"):
                m = json.loads(ws.receive_text())
        assert client.get(f"/api/runs/{second['id']}").json()["queue"] is None
        client.delete(f"/api/runs/{second['id']}")


def test_a_run_sped_up_past_its_start_does_not_make_a_new_run_wait(tmp_path):
    # issue 20: in a room of demo runs, each going from 2x to 10x once its funnels close,
    # the speed-ups committed the workers' cores and every new run waited in line (40 s). A
    # speed-up now plays on what is left: the run keeps the commit it was admitted with
    settings = test_settings(tmp_path, workers=1, worker_load_limit=0.1)
    with KeepingClient(create_app(settings)) as client:
        wait_ready(client)
        first = start(client, overrides={"duration": 600}, speed=2)
        wait_status(client, first["id"], "running")
        r = client.post(f"/api/runs/{first['id']}/speed", json={"speed": 40})
        assert r.status_code == 200, r.text
        # 40x commits about 0.2 cores (40 x ~4 ms a simulated second): past the limit of 0.1
        service = client.app.state.service
        assert wait_for(lambda: service.lifecycle.runs[first["id"]].speed == 40, 10, what="the speed-up")
        h = client.get("/api/health").json()
        assert h["load"]["committed"] <= settings.worker_load_limit
        second = start(client, overrides={"duration": 30}, speed=2)
        assert second["status"] == "running", second  # started, not queued behind the speed-up
        for r in (first, second):
            client.delete(f"/api/runs/{r['id']}")


def test_a_run_interleaved_with_others_stores_the_rows_it_stores_alone(client):
    body = {"preset": "demo-circle", "overrides": {"duration": 12}, "speed": "max"}
    alone = start(client, **body)
    wait_status(client, alone["id"], "finished")
    others = [start(client, overrides={"duration": 60}, speed=5) for _ in range(3)]
    others += [start(client, preset="paper-case-1-com", overrides={"duration": 30}, speed="max")]
    together = start(client, **body)
    wait_status(client, together["id"], "finished")
    assert _data_rows(client, together["id"]) == _data_rows(client, alone["id"])
    assert len(_data_rows(client, alone["id"])) == 12 * 100 + 2  # the header and 1201 rows
    for r in others:
        client.delete(f"/api/runs/{r['id']}")


def test_a_killed_worker_ends_only_the_runs_it_hosted_and_the_others_carry_on(client):
    service = client.app.state.service
    runs = [start(client, overrides={"duration": 120}, speed=1) for _ in range(6)]
    for r in runs:
        wait_status(client, r["id"], "running")
    pid = service.worker_pid(runs[0]["id"])
    victims = {r["id"] for r in runs if service.worker_pid(r["id"]) == pid}
    survivors = {r["id"] for r in runs} - victims
    assert victims and survivors
    os.kill(pid, signal.SIGKILL)
    for run_id in victims:
        failed = wait_status(client, run_id, "failed")
        assert failed["end_cause"] == "worker_died" and "SIGKILL" in failed["reason"]
    for run_id in survivors:
        assert client.get(f"/api/runs/{run_id}").json()["status"] == "running"
        # and still moving
        t0 = client.get(f"/api/runs/{run_id}").json()["progress"]["t"]
        wait_for(lambda i=run_id, t=t0: client.get(f"/api/runs/{i}").json()["progress"]["t"] > t, 30)
    wait_for(lambda: all(s.ready for s in service.pool.slots), 60, what="the killed worker to be replaced")


def test_a_run_whose_chunks_are_too_costly_to_share_is_ended_with_its_cause(client):
    over = {"duration": 5, "integrator.method": "rk4", "integrator.h0": 1e-9}
    run = start(client, preset=DEMO, overrides=over, speed="max")
    ended = wait_status(client, run["id"], "failed")
    assert ended["end_cause"] == "chunk_budget"
    assert "chunk budget" in ended["reason"]
