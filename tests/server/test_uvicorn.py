"""Against a real server process (``python -m auv_ppc serve``: uvicorn on an ephemeral port) with
real websocket clients: a client that stops reading, clients that disconnect mid-run, and
restarts on the same data directory."""

from __future__ import annotations

import asyncio
import json
import re
import signal
import socket
import statistics
import time

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from .conftest import DEMO, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def _status(server, run_id: str) -> dict:
    return server.http.get(f"/api/runs/{run_id}").json()


def _start(server, **body) -> dict:
    body.setdefault("preset", DEMO)
    r = server.http.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def test_a_client_that_stops_reading_is_dropped_and_the_others_never_wait(server_factory, tmp_path):
    server = server_factory(
        tmp_path / "data", workers=1, ws_drop_after_s=1.0, ws_queue_messages=16, log_level="warning"
    )
    server.wait_ready()
    # 120 frames per simulated second at 20x: ~2400 rows/s, enough to fill any buffer
    run = _start(server, overrides={"duration": 600}, speed=20, frame_rate=120)
    url = f"{server.ws_base}/ws/runs/{run['id']}"

    async def main():
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", server.port))
        slow = await connect(url, sock=sock, max_queue=1, compression=None)
        assert json.loads(await slow.recv())["type"] == "hello"
        # ... and never reads again
        fast = await connect(url, compression=None)
        latencies, times = [], []

        async def read_fast():
            async for raw in fast:
                m = json.loads(raw)
                if m["type"] == "frames" and not m["history"]:
                    latencies.append(time.time() - m["produced"])
                    times.extend(m["data"]["t"])

        reader = asyncio.create_task(read_fast())
        deadline = time.monotonic() + 60
        while _status(server, run["id"])["progress"]["clients"] != 1:
            assert time.monotonic() < deadline, "the slow client was never dropped"
            assert not reader.done()
            await asyncio.sleep(0.05)
        dropped_at = len(latencies)
        # the fast client kept getting fresh frames, in order, without conflation gaps
        assert dropped_at > 50
        assert statistics.median(latencies) < 0.1, statistics.median(latencies)
        assert max(latencies) < 1.0, max(latencies)
        assert all(b > a for a, b in zip(times, times[1:]))
        # the slow client, when it reads again, finds its connection closed
        with pytest.raises(ConnectionClosed):
            async with asyncio.timeout(30):
                while True:
                    await slow.recv()

        # a client that vanishes without a close handshake, and one that closes cleanly
        gone = await connect(url, compression=None)
        await gone.recv()
        wait_for(lambda: _status(server, run["id"])["progress"]["clients"] == 2, 10)
        gone.transport.abort()
        await fast.close()
        await reader
        while _status(server, run["id"])["progress"]["clients"] != 0:
            assert time.monotonic() < deadline + 30
            await asyncio.sleep(0.05)
        return _status(server, run["id"])["progress"]["t"]

    t_alone = asyncio.run(main())
    # the run went on without its clients
    wait_for(lambda: _status(server, run["id"])["progress"]["t"] > t_alone + 0.5, 10)
    assert server.http.post(f"/api/runs/{run['id']}/speed", json={"speed": "max"}).status_code == 200
    done = wait_for(lambda: (s := _status(server, run["id"]))["status"] != "running" and s, 60)
    assert done["status"] == "finished", done
    assert server.http.get("/api/health").json()["status"] == "ok"
    log = server.log()
    assert "dropped a websocket client" in log
    assert "Traceback" not in log and "Exception in ASGI" not in log, log[-4000:]


def test_runs_survive_a_restart_and_live_ones_are_marked_interrupted(server_factory, tmp_path):
    data = tmp_path / "data"
    a = server_factory(data, workers=1)
    a.wait_ready()
    fin = _start(a, overrides={"duration": 2}, speed="max")
    wait_for(
        lambda: (
            _status(a, fin["id"])["progress"]["rows"] == 201 and _status(a, fin["id"])["status"] == "finished"
        ),
        60,
    )
    before = _status(a, fin["id"])
    csv_before = a.http.get(f"/api/runs/{fin['id']}/data.csv").text
    live = _start(a, overrides={"duration": 120}, speed=1)
    wait_for(lambda: _status(a, live["id"])["progress"]["rows"] > 0, 30)
    assert a.http.post(f"/api/runs/{live['id']}/gains", json={"K2": 70}).status_code == 200
    a.stop(signal.SIGKILL)  # no chance to clean up: the next start must

    b = server_factory(data, workers=1, log_level="info")  # uvicorn's shutdown line below
    b.wait_ready()
    after = _status(b, fin["id"])
    for key in ("status", "reason", "metrics", "scenario", "created", "finished", "events"):
        assert after[key] == before[key], key
    assert b.http.get(f"/api/runs/{fin['id']}/data.csv").text == csv_before
    was_live = _status(b, live["id"])
    assert was_live["status"] == "interrupted"
    assert "server stopped" in was_live["reason"] and "kept" in was_live["reason"]
    assert was_live["progress"]["rows"] > 0
    assert [e["type"] for e in was_live["events"]] == ["set_gains"]
    rows = [
        r
        for r in b.http.get(f"/api/runs/{live['id']}/data.csv").text.strip().splitlines()
        if not r.startswith("#")
    ]
    assert len(rows) - 1 == was_live["progress"]["rows"]

    # a clean stop (SIGTERM) saves what a live run has and marks it interrupted itself
    again = _start(b, overrides={"duration": 120}, speed=1)
    wait_for(lambda: _status(b, again["id"])["progress"]["t"] > 0.2, 30)
    # uvicorn shuts down gracefully, then re-raises the signal (exit status -15)
    assert b.stop(signal.SIGTERM) in (0, -signal.SIGTERM)
    assert "Application shutdown complete" in b.log()
    c = server_factory(data, workers=1)
    c.wait_ready()
    stopped = _status(c, again["id"])
    assert stopped["status"] == "interrupted" and "server stopped at t =" in stopped["reason"]
    assert stopped["progress"]["rows"] >= 20  # saved at shutdown, not only every 0.5 s
    listed = [r["id"] for r in c.http.get("/api/runs").json()["data"]]
    assert listed == [again["id"], live["id"], fin["id"]]


def test_serve_prints_one_url_then_when_the_workers_are_ready(server_factory, tmp_path):
    """A newcomer's console: the URL to open, the readiness line, nothing else (the default
    log level is warning; viser's own banner with its loopback URL is muted)."""
    server = server_factory(tmp_path / "data", workers=2)  # the dashboard on, as by default

    def ready_line():
        if server.proc.poll() is not None:
            raise AssertionError(f"serve exited ({server.proc.returncode}): {server.log()}")
        return re.search(r"workers ready.*", server.log())

    line = wait_for(ready_line, 150, 0.1, "the workers-ready line").group(0)
    assert line == line.strip() and re.fullmatch(r"workers ready \(2 of 2\) after \d+\.\d s", line), line
    h = server.http.get("/api/health").json()
    assert h["ready"] and h["status"] == "ok"
    log = server.log()
    urls = re.findall(r"\w+://\S+", log)
    # the URL to open, and the presenter's (issue 22 item 8: demo mode chosen, and kept)
    assert urls == [f"{server.base}/", f"{server.base}/?demo=1"], log
    assert server.http.get(urls[0]).status_code == 200  # the dashboard's page
    assert "auv_ppc_demo=1" in server.http.get(urls[1]).headers["set-cookie"]
    lines = log.splitlines()
    assert lines[0].startswith(f"auv-ppc: open {server.base}/ "), log
    assert lines[1].startswith("auv-ppc: for a demo: ") and lines[2] == f"auv-ppc: {line}", log
    assert len(lines) == 3, log
    # Ctrl-C: a clean stop, said in one line, still no other URL
    assert server.stop(signal.SIGINT) == 0
    log = server.log()
    assert log.splitlines()[3:] == ["auv-ppc: stopped"], log
    assert re.findall(r"\w+://\S+", log) == urls
