"""Memory of exports and replays: ``python -m auv_ppc.bench.exports`` (or ``bench.service --exports``).

Starts a real server (``python -m auv_ppc serve``, a temporary data directory), records one
run of the most rows a run may have (360 000: ``demo-circle`` for 360 s at 1000 Hz, at speed
max, a few seconds of simulation), then

1. ``--exports`` (16) concurrent downloads of it, half CSV and half JSON, each read to its
   end as fast as the client can;
2. ``--replays`` (40) concurrent websocket replays of it, each read to its final status;

and prints the server's resident memory before and at its peak during each, sampled every
50 ms from /proc: the sum over the server process and every descendant (the workers'
forkserver and the workers it forked), and the server process alone.

Target (issue 12): 16 concurrent exports of a 360k-row run add at most 200 MB to the
server's RSS. A figure-printing script, not a timed test: it talks only to 127.0.0.1 and
stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import threading
import time

import httpx

from auv_ppc.bench.common import JSON, family, pss_mib, rss_mib, running_server, tree_rss_mib

TARGET_MB = 200.0


class Sampler:
    """Samples the server's RSS (itself, and with its descendants) in a thread."""

    def __init__(self, pid: int, interval: float = 0.05):
        self.pid = pid
        self.interval = interval
        self.peak_total = 0.0
        self.peak_server = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def now(self) -> tuple[float, float]:
        return tree_rss_mib(self.pid), rss_mib(self.pid)

    def _run(self) -> None:
        while not self._stop.is_set():
            total, server = self.now()
            self.peak_total = max(self.peak_total, total)
            self.peak_server = max(self.peak_server, server)
            self._stop.wait(self.interval)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


async def _export(http: httpx.AsyncClient, run_id: str, fmt: str) -> tuple[int, int, int]:
    """(status, bytes, newlines) of one download read to its end."""
    n = lines = 0
    async with http.stream("GET", f"/api/runs/{run_id}/data.{fmt}") as r:
        async for chunk in r.aiter_bytes():
            n += len(chunk)
            lines += chunk.count(b"\n")
        return r.status_code, n, lines


async def _replay(url: str) -> tuple[int, str | None]:
    """(rows of frames received, the final status or an error code) of one replay."""
    from websockets.asyncio.client import connect

    rows = 0
    async with connect(url, compression=None, max_size=2**24) as ws:
        async for raw in ws:
            m = json.loads(raw)
            if m["type"] == "frames":
                rows += m["rows"]
            elif m["type"] == "error":
                return rows, m["code"]
            elif m["type"] == "status" and m["final"]:
                return rows, m["status"]
    return rows, None


async def _record(http: httpx.AsyncClient, args: argparse.Namespace) -> dict:
    body = {
        "preset": args.preset,
        "overrides": {"duration": args.duration, "record_rate": args.record_rate},
        "speed": "max",
    }
    t0 = time.perf_counter()
    r = await http.post("/api/runs", json=body)
    r.raise_for_status()
    run = r.json()
    while run["status"] in ("queued", "running", "paused"):
        await asyncio.sleep(0.25)
        run = (await http.get(f"/api/runs/{run['id']}")).json()
    run["_wall"] = time.perf_counter() - t0
    return run


async def _bench(args: argparse.Namespace, base: str, pid: int) -> int:
    ws_base = "ws" + base[4:]
    async with httpx.AsyncClient(base_url=base, timeout=600, headers=JSON) as http:
        run = await _record(http, args)
        rows = run["progress"]["rows"]
        print(
            f"  recorded run {run['id']}: {args.preset}, {args.duration:g} s at {args.record_rate:g} Hz, "
            f"{rows} rows, {run['status']} in {run['_wall']:.1f} s"
        )
        await asyncio.sleep(1.0)  # let the storage writer settle
        sampler = Sampler(pid)
        before_total, before_server = sampler.now()
        fmts = ["csv" if i % 2 == 0 else "json" for i in range(args.exports)]
        t0 = time.perf_counter()
        with sampler:
            results = await asyncio.gather(*(_export(http, run["id"], f) for f in fmts))
        wall = time.perf_counter() - t0
        statuses = sorted({s for s, _, _ in results})
        ok = [(f, n, lines) for f, (s, n, lines) in zip(fmts, results) if s == 200]
        csv_lines = sorted({lines for f, _, lines in ok if f == "csv"})
        mb = sum(n for _, n, _ in ok) / 2**20
        added = sampler.peak_total - before_total
        print(
            f"  {args.exports} concurrent exports ({fmts.count('csv')} CSV, {fmts.count('json')} JSON): "
            f"HTTP {statuses}, {mb:.0f} MiB sent in {wall:.1f} s; CSV lines {csv_lines} "
            f"(header + {rows} rows)"
        )
        print(
            f"    RSS, server + descendants: {before_total:.0f} MiB before, {sampler.peak_total:.0f} MiB "
            f"peak (+{added:.0f} MiB); server process alone: {before_server:.0f} -> "
            f"{sampler.peak_server:.0f} MiB (+{sampler.peak_server - before_server:.0f} MiB)"
        )
        print(
            f"    target: {args.exports} concurrent exports add at most {TARGET_MB:g} MB: "
            f"{'met' if added * 2**20 <= TARGET_MB * 1e6 else 'NOT met'}"
        )

        await asyncio.sleep(1.0)
        sampler = Sampler(pid)
        before_total, before_server = sampler.now()
        t0 = time.perf_counter()
        url = f"{ws_base}/ws/runs/{run['id']}"
        with sampler:
            replays = await asyncio.gather(*(_replay(url) for _ in range(args.replays)))
        wall = time.perf_counter() - t0
        ends: dict[str | None, int] = {}
        for _, end in replays:
            ends[end] = ends.get(end, 0) + 1
        got = sorted({n for n, end in replays if end == "finished"})
        print(f"  {args.replays} concurrent replays: ends {ends} in {wall:.1f} s; rows each {got}")
        print(
            f"    RSS, server + descendants: {before_total:.0f} MiB before, {sampler.peak_total:.0f} MiB "
            f"peak (+{sampler.peak_total - before_total:.0f} MiB); server process alone: "
            f"{before_server:.0f} -> {sampler.peak_server:.0f} MiB "
            f"(+{sampler.peak_server - before_server:.0f} MiB)"
        )
        pss = sum(pss_mib(p) for p in family(pid))
        print(f"  after: PSS of server + descendants {pss:.0f} MiB")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m auv_ppc.bench.exports",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--exports", type=int, default=16, help="concurrent downloads (half CSV, half JSON)")
    ap.add_argument("--replays", type=int, default=40, help="concurrent websocket replays")
    ap.add_argument("--preset", default="demo-circle", help="the run recorded (fast to simulate)")
    ap.add_argument("--duration", type=float, default=360.0, help="its simulated seconds")
    ap.add_argument("--record-rate", type=float, default=1000.0, help="its recorded rows per second")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--max-exports",
        type=int,
        default=None,
        help="the server's max_concurrent_exports (default: --exports, so every one streams)",
    )
    args = ap.parse_args(argv)
    env = {
        "AUV_PPC_WORKERS": str(args.workers),
        "AUV_PPC_MAX_CONCURRENT_EXPORTS": str(args.max_exports or args.exports),
        "AUV_PPC_MAX_CLIENTS_PER_RUN": str(max(32, args.replays)),
        "AUV_PPC_DASHBOARD": "false",
    }
    print(f"auv-ppc exports and replays benchmark ({os.cpu_count()} cores)")
    try:
        with running_server(env) as (base, proc, warm):
            print(f"  server ready in {warm:.1f} s")
            return asyncio.run(_bench(args, base, proc.pid))
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
