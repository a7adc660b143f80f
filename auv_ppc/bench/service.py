"""Benchmark of the run service: ``python -m auv_ppc.bench.service [--runs N] [--clients M] ...``.

Starts a real server (``python -m auv_ppc serve`` on a free loopback port, its own temporary data
directory), waits for a warm pool, then

1. first frame: POST /api/runs, open its websocket, time until the first frames message
   (several trials, each run cancelled after);
2. load: N concurrent runs with M websocket clients each for the run's duration, and
   prints frames/s delivered, frame latency (worker released the frame -> client parsed
   it) p50/p99, the server's CPU per run and memory (proportional set size).

Targets (the run-service issue): 20 clients on one live run at 60 frames/s with p99 latency
< 50 ms; first frame < 300 ms after POST /api/runs with a warm pool. A figure-printing
script, not a timed test: it talks only to 127.0.0.1 and stops by itself.

``--exports`` runs the memory benchmark of exports and replays instead
(:mod:`auv_ppc.bench.exports`; its own options: ``python -m auv_ppc.bench.exports -h``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import time

import httpx

from auv_ppc.bench.common import JSON, cpu_s, family, percentile, pss_mib, running_server
from server.tokens import RUN_TOKEN_HEADER


async def _client(url: str, stats: dict, first: asyncio.Future | None = None) -> None:
    from websockets.asyncio.client import connect

    async with connect(url, compression=None, max_size=2**24) as ws:
        async for raw in ws:
            now = time.time()
            m = json.loads(raw)
            if m["type"] == "frames":
                if first is not None and not first.done():
                    first.set_result(time.perf_counter())
                if not m["history"] and m["produced"] is not None:
                    stats["lat"].append(now - m["produced"])
                    stats["rows"] += m["rows"]
                    stats["msgs"] += 1
                    stats["conflated"] += m["conflated"]
            elif m["type"] == "status" and m["final"]:
                return


async def _first_frame(base: str, ws_base: str, http: httpx.AsyncClient, preset: str) -> float:
    loop = asyncio.get_running_loop()
    t0 = time.perf_counter()
    r = await http.post("/api/runs", json={"preset": preset, "overrides": {"duration": 5}})
    r.raise_for_status()
    run = r.json()
    first = loop.create_future()
    task = asyncio.create_task(
        _client(f"{ws_base}/ws/runs/{run['id']}", {"lat": [], "rows": 0, "msgs": 0, "conflated": 0}, first)
    )
    t1 = await asyncio.wait_for(first, 30)
    await http.delete(f"/api/runs/{run['id']}", headers={**JSON, RUN_TOKEN_HEADER: run["control_token"]})
    await asyncio.wait_for(task, 30)
    return t1 - t0


async def _bench(args, base: str, ws_base: str, server_pid: int) -> dict:
    # state changes need a JSON content type (server.security), bodiless ones too
    async with httpx.AsyncClient(base_url=base, timeout=30, headers=JSON) as http:
        # 1. first frame after POST, warm pool
        firsts = []
        for _ in range(args.first_frame_trials):
            firsts.append(await _first_frame(base, ws_base, http, args.preset))
            while (await http.get("/api/health")).json()["workers"]["busy"]:
                await asyncio.sleep(0.01)

        # 2. N runs x M clients
        runs = []
        for _ in range(args.runs):
            r = await http.post(
                "/api/runs",
                json={
                    "preset": args.preset,
                    "overrides": {"duration": args.duration},
                    "speed": args.speed,
                    "frame_rate": args.frame_rate,
                },
            )
            r.raise_for_status()
            runs.append(r.json())
        stats = [{"lat": [], "rows": 0, "msgs": 0, "conflated": 0} for _ in range(args.runs * args.clients)]
        fam = family(server_pid)
        cpu0 = {p: cpu_s(p) or 0.0 for p in fam}
        t0 = time.perf_counter()
        tasks = [
            asyncio.create_task(_client(f"{ws_base}/ws/runs/{run['id']}", stats[i * args.clients + k]))
            for i, run in enumerate(runs)
            for k in range(args.clients)
        ]
        rss_peak = 0.0
        while not all(t.done() for t in tasks):
            rss_peak = max(rss_peak, sum(pss_mib(p) for p in family(server_pid)))
            await asyncio.sleep(0.25)
        wall = time.perf_counter() - t0
        for t in tasks:
            t.result()
        cpu = {p: (cpu_s(p) or 0.0) - cpu0.get(p, 0.0) for p in fam}
        return {
            "firsts": firsts,
            "stats": stats,
            "wall": wall,
            "cpu_server": cpu[server_pid],
            "cpu_workers": sum(v for p, v in cpu.items() if p != server_pid),
            "rss_peak": rss_peak,
            "runs": runs,
        }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--exports" in argv:
        from auv_ppc.bench.exports import main as exports_main

        return exports_main([a for a in argv if a != "--exports"])
    ap = argparse.ArgumentParser(
        prog="python -m auv_ppc.bench.service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--runs", type=int, default=1, help="concurrent runs (N)")
    ap.add_argument("--clients", type=int, default=20, help="websocket clients per run (M)")
    ap.add_argument("--frame-rate", type=float, default=60.0, help="frames per simulated second")
    ap.add_argument("--speed", default="1", help='speed factor, or "max"')
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--preset", default="demo-sinusoid")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    ap.add_argument("--first-frame-trials", type=int, default=10)
    ap.add_argument("--exports", action="store_true", help="the exports and replays memory benchmark")
    args = ap.parse_args(argv)
    args.speed = "max" if args.speed == "max" else float(args.speed)

    env = {
        "AUV_PPC_MAX_CLIENTS_PER_RUN": str(max(32, args.clients)),
        "AUV_PPC_MAX_FRAME_RATE": str(max(120.0, args.frame_rate)),
        "AUV_PPC_MAX_QUEUED_RUNS": str(max(16, args.runs)),
        # every run comes from this one client: its quotas must not be what is measured
        "AUV_PPC_MAX_RUNS_PER_CLIENT": str(max(4, args.runs)),
        "AUV_PPC_CREATION_BURST": str(max(10, args.runs + args.first_frame_trials)),
    }
    if args.workers:
        env["AUV_PPC_WORKERS"] = str(args.workers)
    try:
        with running_server(env) as (base, proc, warm):
            ws_base = "ws" + base[4:]
            res = asyncio.run(_bench(args, base, ws_base, proc.pid))
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1

    lat = [x for s in res["stats"] for x in s["lat"]]
    rows = sum(s["rows"] for s in res["stats"])
    msgs = sum(s["msgs"] for s in res["stats"])
    n_clients = args.runs * args.clients
    wall = res["wall"]
    per_client_fps = [s["rows"] / wall for s in res["stats"]]
    p50, p99 = percentile(lat, 50) * 1e3, percentile(lat, 99) * 1e3
    first = [f * 1e3 for f in res["firsts"]]
    print(f"auv-ppc run service benchmark ({os.cpu_count()} cores; pool ready in {warm:.1f} s)")
    print(
        f"  load: {args.runs} run(s) x {args.clients} client(s), {args.preset}, "
        f"{args.duration:g} s simulated at speed {args.speed}, {args.frame_rate:g} frames/s"
    )
    print(
        f"  frames delivered:   {rows / wall:9.0f} frames/s in total, "
        f"{statistics.mean(per_client_fps):.1f} frames/s per client "
        f"(min {min(per_client_fps):.1f}), {msgs / wall:.0f} messages/s; "
        f"{sum(s['conflated'] for s in res['stats'])} frames conflated"
    )
    print(
        f"  frame latency:      p50 {p50:6.2f} ms   p99 {p99:6.2f} ms   max {max(lat) * 1e3:.2f} ms"
        f"   ({len(lat)} messages)"
    )
    print(
        f"  first frame:        p50 {statistics.median(first):6.1f} ms   max {max(first):.1f} ms "
        f"after POST /api/runs ({len(first)} trials, warm pool)"
    )
    print(
        f"  server CPU:         {100 * res['cpu_server'] / wall:5.1f} % of a core for "
        f"{n_clients} client(s) ({100 * res['cpu_server'] / wall / args.runs:.1f} % per run); "
        f"workers {100 * res['cpu_workers'] / wall / args.runs:.1f} % of a core per run"
    )
    print(f"  memory (PSS):       {res['rss_peak']:.0f} MiB peak (server, forkserver, workers)")
    if args.runs == 1 and args.clients >= 20 and args.frame_rate >= 60 and args.speed == 1.0:
        ok_lat = p99 < 50
        ok_rate = min(per_client_fps) >= 0.95 * args.frame_rate * (args.duration / wall)
        print(f"  target 20 clients x 60 frames/s, p99 < 50 ms: {'met' if ok_lat and ok_rate else 'NOT met'}")
    print(f"  target first frame < 300 ms: {'met' if max(first) < 300 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
