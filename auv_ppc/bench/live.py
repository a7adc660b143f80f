"""Benchmark of a room full of live runs: ``python -m auv_ppc.bench.live [--runs 50] ...``.

Starts a real server (``python -m auv_ppc serve`` on a free loopback port, a temporary data
directory, the default number of workers, per-client limits raised so one bench can play
the whole room) and, over REST and websockets only:

1. **room**: N live demo runs at ``--speed`` (default 50 at 2x), started evenly over
   ``--spread`` seconds (10), each watched by its own websocket client. Printed: how many
   were queued, time from POST to first movement (the first frame past t = 0) of the 1st,
   10th and last run, frame lateness (a frame of simulated time t is due at the run's first
   frame + t / speed: as the worker released it, and as the client received it) p50/p99 and
   the fraction within 100 ms, each run's simulated time against speed x wall time
   ``--hold`` seconds (10) after the last one started, the server's CPU (all its processes)
   and resident memory;
2. **mixed**: one "max"-speed 500 s paper run beside M paced demo runs (30): the paced
   runs' lateness and the max run's simulated seconds per wall second;
3. **faults**: 1,000 run creations in a burst (answers by status code), 30 websocket
   clients that vanish mid-run, a run whose chunks need more than the chunk budget beside
   paced ones, and a worker killed with its runs on it (how many ended ``worker_died``,
   whether the others went on).

Throughout, ``/api/health`` is asked every 50 ms from a process of its own
(:class:`auv_ppc.bench.common.HealthProbe`) and its response times are printed per phase (the goal: under
100 ms). Figures only, no assertions: it talks only to 127.0.0.1,
every loop is bounded, and it stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import httpx

from auv_ppc.bench.common import (
    JSON,
    HealthProbe,
    family,
    load_average,
    parent,
    percentile,
    running_server,
    tree_cpu_s,
    tree_rss_mib,
)
from server.tokens import RUN_TOKEN_HEADER

DEMOS = ("demo-sinusoid", "demo-circle", "demo-figure-eight")
ROOM_LIMITS = {
    "AUV_PPC_MAX_RUNS_PER_CLIENT": "2000",
    "AUV_PPC_CREATION_BURST": "2000",
    "AUV_PPC_MAX_CREATIONS_PER_MINUTE": "100000",
    "AUV_PPC_MAX_QUEUED_RUNS": "100",
    "AUV_PPC_MAX_CLIENTS_PER_RUN": "8",
}


@dataclass
class Watch:
    """One run and what its websocket client saw."""

    run_id: str
    speed: float | str
    posted: float  # wall (time.time()) when POST /api/runs was sent
    status: str = ""
    first_move: float | None = None  # wall when the first frame past t = 0 arrived
    anchor: tuple[float, float] | None = None  # (produced, t_sim) of its first frame
    released_late: list[float] = field(default_factory=list)  # s, produced - due
    received_late: list[float] = field(default_factory=list)  # s, received - due
    t_sim: float = 0.0
    busy: bool = False
    final: dict[str, Any] | None = None


async def watch(base: str, w: Watch, stop: asyncio.Event, vanish_after: float | None = None) -> None:
    from websockets.asyncio.client import connect

    url = base.replace("http", "ws", 1) + f"/ws/runs/{w.run_id}"
    try:
        async with connect(url, compression=None, max_size=2**24, open_timeout=30) as ws:
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                now = time.time()
                m = json.loads(raw)
                if m["type"] == "frames" and not m["history"] and m["produced"] is not None:
                    t, produced = float(m["t_sim"]), float(m["produced"])
                    w.t_sim, w.busy = t, bool(m.get("busy"))
                    if w.anchor is None:
                        w.anchor = (produced, t)
                    elif w.speed != "max":
                        due = w.anchor[0] + (t - w.anchor[1]) / float(w.speed)
                        w.released_late.append(produced - due)
                        w.received_late.append(now - due)
                    if w.first_move is None and t > 0:
                        w.first_move = now
                    if vanish_after is not None and now - w.posted > vanish_after:
                        ws.transport.abort()  # gone without a close frame, mid-run
                        return
                elif m["type"] == "status" and m.get("final"):
                    w.final = m
                    return
    except Exception as exc:  # noqa: BLE001 - a bench reports, it does not stop
        w.status = f"watch failed: {type(exc).__name__}: {exc}"


@contextlib.asynccontextmanager
async def probing(http: httpx.AsyncClient) -> AsyncIterator[HealthProbe]:
    """A HealthProbe of ``http``'s server (from a process of its own) while the block runs."""
    probe = HealthProbe(str(http.base_url))
    probe.__enter__()
    try:
        yield probe
    finally:
        await asyncio.to_thread(probe.__exit__, None, None, None)


#: the control token of every run the bench created (run id -> token): cancelling needs it
CONTROL_TOKENS: dict[str, str] = {}


async def post_run(http: httpx.AsyncClient, preset: str, speed: float | str, **over: Any) -> tuple[int, dict]:
    body: dict[str, Any] = {"preset": preset, "speed": speed}
    if over:
        body["overrides"] = over
    r = await http.post("/api/runs", json=body, headers=JSON)
    run = r.json()
    if r.status_code == 201:
        CONTROL_TOKENS[run["id"]] = run["control_token"]
    return r.status_code, run


async def cancel_all(http: httpx.AsyncClient) -> None:
    for _ in range(20):
        page = (await http.get("/api/runs", params={"limit": 500})).json()["data"]
        live = [r["id"] for r in page if r["status"] in ("queued", "running", "paused")]
        if not live:
            return
        answers = await asyncio.gather(
            *(
                http.delete(f"/api/runs/{i}", headers={**JSON, RUN_TOKEN_HEADER: CONTROL_TOKENS.get(i, "")})
                for i in live
            )
        )
        refused = [r for r in answers if r.status_code not in (200, 204, 404)]
        if refused:  # the phases would overlap, and the figures mean nothing
            raise RuntimeError(f"cancel refused: {refused[0].status_code} {refused[0].text[:200]}")


def late_line(label: str, watches: list[Watch]) -> str:
    rel = [x for w in watches for x in w.released_late]
    rec = [x for w in watches for x in w.received_late]
    on_time = sum(1 for x in rec if x <= 0.1) / len(rec) if rec else float("nan")
    return (
        f"  {label}: {len(rec)} frames; lateness as released p50 {percentile(rel, 50) * 1e3:.1f} / p99 "
        f"{percentile(rel, 99) * 1e3:.1f} ms, as received p50 {percentile(rec, 50) * 1e3:.1f} / p99 "
        f"{percentile(rec, 99) * 1e3:.1f} ms; {on_time:.1%} of frames received within 100 ms of due"
    )


async def start_watched(
    http: httpx.AsyncClient,
    base: str,
    n: int,
    speed: float | str,
    spread: float,
    stop: asyncio.Event,
    **over: Any,
) -> tuple[list[Watch], list[asyncio.Task], int]:
    watches, tasks, queued = [], [], 0
    t0 = time.monotonic()
    for k in range(n):
        await asyncio.sleep(max(0.0, t0 + k * spread / max(1, n - 1) - time.monotonic()) if n > 1 else 0)
        posted = time.time()
        code, run = await post_run(http, DEMOS[k % len(DEMOS)], speed, **over)
        if code != 201:
            print(f"  run {k + 1}: HTTP {code}: {run.get('detail')}")
            continue
        queued += run["status"] == "queued"
        w = Watch(run["id"], speed, posted, run["status"])
        watches.append(w)
        tasks.append(asyncio.create_task(watch(base, w, stop)))
    return watches, tasks, queued


async def room(base: str, pid: int, n: int, speed: float, spread: float, hold: float) -> None:
    print(f"\n1. room: {n} demo runs at {speed:g}x started over {spread:g} s ({load_average()})")
    async with httpx.AsyncClient(base_url=base, timeout=30) as http, probing(http) as probe:
        probe.phase = "room"
        stop = asyncio.Event()
        cpu0, wall0 = sum(tree_cpu_s(pid).values()), time.perf_counter()
        watches, tasks, queued = await start_watched(http, base, n, speed, spread, stop)
        health = (await http.get("/api/health")).json()
        await asyncio.sleep(hold)
        now = time.time()
        ratios = [w.t_sim / (speed * (now - w.posted)) for w in watches]
        ended = [(await http.get(f"/api/runs/{w.run_id}")).json() for w in watches if w.final is not None]
        cpu = (sum(tree_cpu_s(pid).values()) - cpu0) / (time.perf_counter() - wall0)
        rss = tree_rss_mib(pid)
        stop.set()
        await asyncio.gather(*tasks)
        await cancel_all(http)
    firsts = [(w.first_move - w.posted) if w.first_move else float("nan") for w in watches]
    print(f"  queued at creation: {queued} of {len(watches)}; health after the last start: {health['runs']}")
    print(f"  load: {health['load']}")
    if ended:
        causes = sorted({(v["status"], v["end_cause"], v["reason"]) for v in ended}, key=str)
        print(f"  {len(ended)} runs ended before the end of the hold: {causes[:3]}")
    picks = [(1, 0), (10, 9), (len(firsts), len(firsts) - 1)]
    print(
        "  POST to first movement: "
        + ", ".join(f"run {k}: {firsts[i] * 1e3:.0f} ms" for k, i in picks if i < len(firsts))
    )
    print(late_line("paced frames", watches))
    print(
        f"  simulated time / (speed x wall time) {hold:g} s after the last start: min {min(ratios):.3f}, "
        f"median {percentile(ratios, 50):.3f} (goal >= 0.8); {sum(w.busy for w in watches)} runs said busy"
    )
    print(f"  server CPU (all its processes): {cpu:.2f} cores; resident memory {rss:.0f} MiB")
    print(probe.line("room"))


async def mixed(base: str, n: int, speed: float, hold: float) -> None:
    print(f"\n2. mixed: one max-speed 500 s paper run beside {n} demo runs at {speed:g}x")
    async with httpx.AsyncClient(base_url=base, timeout=30) as http, probing(http) as probe:
        probe.phase = "mixed"
        stop = asyncio.Event()
        _, heavy = await post_run(http, "paper-case-1-k2000", "max")
        hw = Watch(heavy["id"], "max", time.time())
        tasks = [asyncio.create_task(watch(base, hw, stop))]
        watches, more, _ = await start_watched(http, base, n, speed, 2.0, stop)
        await asyncio.sleep(hold)
        rate = hw.t_sim / (time.time() - hw.posted)
        stop.set()
        await asyncio.gather(*tasks, *more)
        await cancel_all(http)
    print(late_line("paced frames", watches))
    print(
        f"  the max run: {hw.t_sim:.1f} simulated s in {time.time() - hw.posted:.1f} s "
        f"({rate:.1f} sim s / wall s)"
    )
    print(probe.line("mixed"))


def worker_pids(pid: int) -> list[int]:
    """The server's worker processes: its descendants two levels down (server -> forkserver
    -> workers)."""
    kids = [p for p in family(pid) if p != pid]
    forkservers = {p for p in kids if parent(p) == pid}
    return [p for p in kids if parent(p) in forkservers]


def many_requests(base: str) -> httpx.AsyncClient:
    """A client for many requests at once: 64 connections, a request waits for one as long
    as it takes (a burst queues in the pool, by design)."""
    timeout = httpx.Timeout(60.0, pool=None)
    return httpx.AsyncClient(base_url=base, timeout=timeout, limits=httpx.Limits(max_connections=64))


async def burst(base: str) -> None:
    """1,000 creations at once from one client, on a server with the default limits."""
    print("\n3. faults (a burst on a server with the default settings, the rest on the room's)")
    async with many_requests(base) as http, probing(http) as probe:
        probe.phase = "a burst of 1,000 creations"
        codes: dict[int, int] = {}

        async def one() -> None:
            code, _ = await post_run(http, "demo-sinusoid", 2.0, duration=30)
            codes[code] = codes.get(code, 0) + 1

        t0 = time.perf_counter()
        await asyncio.gather(*(one() for _ in range(1000)))
        print(
            f"  1,000 creations in {time.perf_counter() - t0:.1f} s: answers by status "
            f"{dict(sorted(codes.items()))}"
        )
        print(probe.line(probe.phase))
        await cancel_all(http)


async def faults(base: str, pid: int) -> None:
    async with many_requests(base) as http, probing(http) as probe:
        probe.phase = "30 clients vanishing mid-run"
        stop = asyncio.Event()
        ws: list[Watch] = []
        tasks = []
        for k in range(30):
            code, run = await post_run(http, DEMOS[k % 3], 2.0, duration=60)
            w = Watch(run["id"], 2.0, time.time())
            ws.append(w)
            tasks.append(asyncio.create_task(watch(base, w, stop, vanish_after=1.0 + k * 0.05)))
        await asyncio.gather(*tasks)
        await asyncio.sleep(1.0)
        states = [(await http.get(f"/api/runs/{w.run_id}")).json()["status"] for w in ws]
        print(f"  after their clients vanished: runs {dict((s, states.count(s)) for s in set(states))}")
        print(probe.line(probe.phase))
        await cancel_all(http)

        probe.phase = "a run over its chunk budget beside paced runs"
        stop = asyncio.Event()
        paced, ptasks, _ = await start_watched(http, base, 20, 2.0, 1.0, stop)
        code, bad = await post_run(
            http,
            "demo-sinusoid",
            "max",
            duration=5,
            **{"integrator.method": "rk4", "integrator.h0": 1e-9},
        )
        for _ in range(200):
            v = (await http.get(f"/api/runs/{bad['id']}")).json()
            if v["status"] not in ("queued", "running"):
                break
            await asyncio.sleep(0.1)
        await asyncio.sleep(3.0)
        stop.set()
        await asyncio.gather(*ptasks)
        print(f"  the absurd run: {v['status']}, end cause {v['end_cause']}")
        print(late_line("the paced runs beside it", paced))
        print(probe.line(probe.phase))
        await cancel_all(http)

        probe.phase = "a worker killed with its runs"
        runs = []
        for k in range(60):
            code, run = await post_run(http, DEMOS[k % 3], 1.0, duration=120)
            if code == 201:
                runs.append(run["id"])
        await asyncio.sleep(2.0)
        workers = worker_pids(pid)
        victim = workers[0] if workers else None
        if victim is not None:
            os.kill(victim, signal.SIGKILL)
        await asyncio.sleep(3.0)
        states = [(await http.get(f"/api/runs/{i}")).json() for i in runs]
        died = sum(1 for s in states if s["end_cause"] == "worker_died")
        going = sum(1 for s in states if s["status"] == "running")
        print(
            f"  {len(runs)} runs on {len(workers)} workers; killed pid {victim}: {died} ended "
            f"worker_died, {going} still running"
        )
        print(probe.line(probe.phase))
        await cancel_all(http)


async def main_async(args: argparse.Namespace) -> None:
    with running_server(ROOM_LIMITS) as (base, proc, ready_s):
        print(f"server ready in {ready_s:.1f} s; {load_average()}")
        if "room" in args.parts:
            await room(base, proc.pid, args.runs, args.speed, args.spread, args.hold)
        if "mixed" in args.parts:
            await mixed(base, args.mixed, args.speed, args.hold)
        if "faults" in args.parts:
            with running_server() as (plain, _, _):
                await burst(plain)
            await faults(base, proc.pid)
    print(f"\nat the end: {load_average()}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m auv_ppc.bench.live", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=50, help="live runs in the room (default 50)")
    p.add_argument("--speed", type=float, default=2.0, help="their speed factor (default 2)")
    p.add_argument("--spread", type=float, default=10.0, help="seconds over which they start (default 10)")
    p.add_argument(
        "--hold", type=float, default=10.0, help="seconds to watch after the last start (default 10)"
    )
    p.add_argument("--mixed", type=int, default=30, help="paced runs beside the max run (default 30)")
    p.add_argument(
        "--parts", nargs="+", default=["room", "mixed", "faults"], choices=["room", "mixed", "faults"]
    )
    args = p.parse_args(argv)
    if hasattr(sys.stdout, "reconfigure"):
        sys.stdout.reconfigure(line_buffering=True)  # figures as they come, into a file too
    asyncio.run(main_async(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
