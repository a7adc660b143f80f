"""Worker processes that die or hang: the run fails (or is cancelled) with a reason, the
worker is replaced, and the other runs go on."""

from __future__ import annotations

import json
import os
import signal
import sys

import pytest

from .conftest import start, wait_for, wait_ready, wait_status

pytestmark = pytest.mark.timeout(120)


def test_a_killed_worker_fails_its_run_is_replaced_and_other_runs_go_on(client):
    manager = client.app.state.service
    victim = start(client, overrides={"duration": 60}, speed=1)
    other = start(client, overrides={"duration": 4}, speed=2)
    for r in (victim, other):
        wait_status(client, r["id"], "running")
    pid = manager.worker_pid(victim["id"])
    assert pid and pid != manager.worker_pid(other["id"])
    wait_for(lambda: client.get(f"/api/runs/{victim['id']}").json()["progress"]["rows"] > 0)
    with client.websocket_connect(f"/ws/runs/{victim['id']}") as ws:
        assert json.loads(ws.receive_text())["type"] == "hello"
        os.kill(pid, signal.SIGKILL)
        while True:
            m = json.loads(ws.receive_text())
            if m["type"] == "status" and m["final"]:
                break
    assert m["status"] == "failed" and "SIGKILL" in m["reason"]
    assert m["end_cause"] == "worker_died"
    failed = client.get(f"/api/runs/{victim['id']}").json()
    assert (failed["status"], failed["end_cause"]) == ("failed", "worker_died")
    assert "worker process running this run died (killed by SIGKILL)" in failed["reason"]
    assert failed["progress"]["rows"] > 0  # what it had recorded is kept
    # the other run never noticed
    done = wait_status(client, other["id"], "finished", 60)
    assert done["reason"] is None and done["progress"]["fraction"] == 1.0
    # the dead worker is replaced; the pool serves new runs
    h = wait_ready(client)
    assert h["workers"]["alive"] == 2 and h["status"] == "ok"
    assert all(s.pid != pid for s in manager.pool.slots)
    again = start(client, overrides={"duration": 1}, speed="max")
    wait_status(client, again["id"], "finished", 60)


def test_a_worker_that_does_not_stop_a_cancelled_run_is_killed_and_replaced(client):
    manager = client.app.state.service
    run = start(client, overrides={"duration": 60}, speed=1)
    wait_status(client, run["id"], "running")
    pid = manager.worker_pid(run["id"])
    os.kill(pid, signal.SIGSTOP)  # a worker that no longer answers
    try:
        r = client.delete(f"/api/runs/{run['id']}")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        # the API answered at once; after cancel_grace_s the worker is killed and replaced
        wait_for(
            lambda: all(s.pid != pid for s in manager.pool.slots), 30, what="the hung worker to be replaced"
        )
    finally:
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    wait_ready(client)
    assert client.get(f"/api/runs/{run['id']}").json()["status"] == "cancelled"


def _parent_pid(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:  # "pid (comm) state ppid ...": comm may hold spaces
        return int(f.read().rsplit(")", 1)[1].split()[1])


@pytest.mark.skipif(sys.platform != "linux", reason="workers are forked from a forkserver on Linux only")
def test_workers_are_forked_warm_from_the_forkserver_so_a_replacement_loads_nothing(client):
    service = client.app.state.service
    wait_ready(client)
    # every worker held the compiled simulation before its own warm-up ran
    assert all(s.inherited for s in service.pool.slots)
    slot = service.pool.slots[0]
    old = slot.pid
    os.kill(old, signal.SIGKILL)
    wait_for(lambda: slot.ready and slot.pid != old, 60, what="the replacement to be ready")
    assert slot.inherited
    # its parent is the forkserver, which this process started, not this process
    forkserver = _parent_pid(slot.pid)
    assert forkserver != os.getpid() and _parent_pid(forkserver) == os.getpid()


def test_workers_run_at_a_lower_cpu_priority_than_the_server(client):
    """When the cores are full the event loop (health, controls, relayed frames) must be
    scheduled before the simulations (Settings.worker_nice, 5 by default)."""
    service = client.app.state.service
    wait_ready(client)
    step = service.settings.worker_nice
    assert step > 0
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    for slot in service.pool.slots:
        assert os.getpriority(os.PRIO_PROCESS, slot.pid) == min(19, mine + step)
