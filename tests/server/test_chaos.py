"""Chaos against a real server process: a worker SIGKILLed mid-run, then the server itself.

What must hold (issue "shared server", Tests): nothing that had finished is lost or changed,
byte for byte; the run whose worker died ends ``failed`` with its reason, and keeps that
after the restart; the runs that were live when the server died are ``interrupted`` with
what they had recorded; and the restarted server serves new runs.
"""

from __future__ import annotations

import hashlib
import os
import signal
from pathlib import Path

import pytest

from .conftest import DEMO, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

#: the parts of a stored run that must survive a crash unchanged (progress included: an
#: ended run's rows are final)
KEPT = ("status", "end_cause", "reason", "metrics", "scenario", "created", "finished", "events", "progress")


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(d.name))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def worker_pids(server_pid: int) -> list[int]:
    """The worker processes of a server: the children of the forkserver it started."""
    forkservers = [c for c in _children(server_pid) if "forkserver" in _cmdline(c)]
    assert len(forkservers) == 1, f"one forkserver under the server, found {forkservers}"
    return _children(forkservers[0])


def _start(server, **body) -> dict:
    body.setdefault("preset", DEMO)
    r = server.http.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def _status(server, run_id: str) -> dict:
    r = server.http.get(f"/api/runs/{run_id}")
    assert r.status_code == 200, r.text
    return r.json()


def _fingerprint(server, run_id: str) -> tuple[dict, str, str]:
    """A run's stored record (the kept fields) and the sha256 of both its exports."""
    view = _status(server, run_id)
    csv = server.http.get(f"/api/runs/{run_id}/data.csv")
    js = server.http.get(f"/api/runs/{run_id}/data.json")
    assert csv.status_code == js.status_code == 200
    return (
        {k: view[k] for k in KEPT},
        hashlib.sha256(csv.content).hexdigest(),
        hashlib.sha256(js.content).hexdigest(),
    )


def test_a_worker_then_the_server_killed_mid_run_loses_nothing_finished(server_factory, tmp_path):
    data = tmp_path / "data"
    # one run per worker, so the third live run queues (a queued run at the kill is part of
    # what is checked); tests/server/test_room.py kills a worker hosting many runs
    a = server_factory(data, workers=2, max_queued_runs=8, max_runs_per_worker=1)
    a.wait_ready()

    # finished runs of several kinds: plain, paced, and a diverging configuration
    finished = [
        _start(a, overrides={"duration": 3}, speed="max"),
        _start(a, overrides={"duration": 2, "controller.gains.K2": 60}, speed="max"),
        _start(a, preset="paper-case-1", overrides={"duration": 4}, speed="max"),
    ]
    for run in finished:
        wait_for(lambda r=run: _status(a, r["id"])["status"] not in ("queued", "running"), 90)

    # two long live runs, one on each worker, and one queued behind them
    live = [_start(a, overrides={"duration": 600}, speed=1) for _ in range(2)]
    queued = _start(a, overrides={"duration": 600}, speed=1)
    for run in live:
        wait_for(lambda r=run: _status(a, r["id"])["progress"]["rows"] > 0, 60, what="rows recorded")
    assert _status(a, queued["id"])["status"] == "queued"

    # 1. a worker dies: its run fails, its replacement takes the queued run
    workers = worker_pids(a.proc.pid)
    assert len(workers) == 2, workers
    os.kill(workers[0], signal.SIGKILL)
    ended = wait_for(
        lambda: [r for r in live if _status(a, r["id"])["status"] != "running"], 30, what="the victim's run"
    )
    assert len(ended) == 1, "one worker died, so exactly one run ends"
    victim = ended[0]
    survivor = next(r for r in live if r is not victim)
    failed = _status(a, victim["id"])
    assert (failed["status"], failed["end_cause"]) == ("failed", "worker_died"), failed
    assert "SIGKILL" in failed["reason"] and failed["progress"]["rows"] > 0
    wait_for(lambda: _status(a, queued["id"])["status"] == "running", 30, what="the queued run to start")
    wait_for(lambda: _status(a, queued["id"])["progress"]["rows"] > 0, 30)
    assert _status(a, survivor["id"])["status"] == "running"

    ended_runs = [r["id"] for r in finished] + [victim["id"]]
    before = {run_id: _fingerprint(a, run_id) for run_id in ended_runs}
    rows_seen = {r["id"]: _status(a, r["id"])["progress"]["rows"] for r in (survivor, queued)}

    # 2. the server dies without a chance to clean up, its workers with it
    orphans = [p for p in _children(a.proc.pid) if p != workers[0]]
    orphans += [w for f in orphans for w in _children(f)]
    a.stop(signal.SIGKILL)
    # its forkserver and workers notice that it is gone and exit (none is left simulating)
    for pid in orphans:
        wait_for(lambda p=pid: _proc_state(p) in ("X", "Z"), 30, what=f"process {pid} to exit")

    b = server_factory(data, workers=2, log_level="info")
    b.wait_ready()
    # nothing that had ended changed, byte for byte
    for run_id, fingerprint in before.items():
        assert _fingerprint(b, run_id) == fingerprint, run_id
    # the live ones are interrupted, with what they had recorded (at least what was seen)
    for run_id, seen in rows_seen.items():
        view = _status(b, run_id)
        assert (view["status"], view["end_cause"]) == ("interrupted", "interrupted"), view
        assert "server stopped" in view["reason"]
        assert view["progress"]["rows"] >= seen
        rows = [
            r
            for r in b.http.get(f"/api/runs/{run_id}/data.csv").text.strip().splitlines()
            if not r.startswith("#")
        ]
        assert len(rows) - 1 == view["progress"]["rows"]
    assert "marked 2 run(s) left live by the last server as interrupted" in b.log()
    listed = {r["id"] for r in b.http.get("/api/runs", params={"limit": 50}).json()["data"]}
    assert listed == set(ended_runs) | set(rows_seen)

    # and it serves new runs
    again = _start(b, overrides={"duration": 1}, speed="max")
    wait_for(lambda: _status(b, again["id"])["status"] == "finished", 60)
    health = b.http.get("/api/health").json()
    assert health["status"] == "ok" and health["storage_problem"] is None
    assert "Traceback" not in b.log()


def _proc_state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "X"
