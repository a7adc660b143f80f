"""Benchmark of worker readiness: ``python -m auv_ppc.bench.workers [--trials N] [--kills K]``.

Prints, with numba's cache already filled (the first thing it does is compile it if needed):

1. ``auv-ppc serve`` as a newcomer starts it: seconds from the launch to its
   ``workers ready`` line, and the pool's own figure on that line (from the first worker
   started), ``--trials`` times;
2. a replaced worker: in this process, a run service's worker is SIGKILLed and the time until
   its replacement has sent Ready is taken from the service's own clocks, ``--kills`` times,
   once with the forkserver the service uses and once with multiprocessing's ``spawn`` (the
   way workers were started before) for comparison.

Target (the start-up issue): a worker, new or replaced, ready within 2 s once the cache
exists. A figure-printing script, not a timed test; it talks only to 127.0.0.1.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from multiprocessing.connection import Connection

READY_LINE = re.compile(r"workers ready \((\d+) of (\d+)\) after ([0-9.]+) s")


def serve_ready(timeout: float = 300.0) -> tuple[float, float]:
    """Launch ``auv-ppc serve`` (temporary data directory, free port); return (seconds from
    the launch to its ready line, the pool's figure printed on it), then stop it."""
    # imported here: this module is the forkserver's children's main module (Python 3.11
    # re-imports it in each), and httpx at its top would add ~0.15 s to every replacement
    from auv_ppc.bench.common import free_port

    with tempfile.TemporaryDirectory(prefix="auv-ppc-bench-") as tmp:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "auv_ppc", "serve", "--port", str(free_port()), "--data-dir", tmp],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            assert proc.stdout is not None
            seen: list[str] = []
            for line in proc.stdout:
                seen.append(line)
                m = READY_LINE.search(line)
                if m:
                    return time.perf_counter() - t0, float(m.group(3))
                if time.perf_counter() - t0 > timeout:
                    break
            raise RuntimeError("auv-ppc serve printed no ready line:\n" + "".join(seen[-30:]))
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()


async def _replacements(kills: int, spawn: bool) -> tuple[list[float], float | None]:
    """Seconds from each SIGKILL to the replacement's Ready, and the pool's first readiness."""
    from server import pool
    from server.service import RunService
    from server.settings import Settings

    if spawn:  # the old way, for comparison: every worker a fresh interpreter
        pool.worker_context = lambda: multiprocessing.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="auv-ppc-bench-") as tmp:
        service = RunService(Settings(data_dir=tmp, workers=2, log_level="warning"))
        await service.start()
        try:
            health = await asyncio.wait_for(service.wait_ready(), 300)
            out = []
            for _ in range(kills):
                await asyncio.sleep(0.3)
                slot = service.pool.slots[0]
                gen, pid = slot.gen, slot.pid
                assert pid is not None
                t_kill = time.monotonic()
                os.kill(pid, signal.SIGKILL)
                while slot.gen == gen or not slot.ready:
                    await asyncio.sleep(0.001)
                assert slot.ready_at is not None
                out.append(slot.ready_at - t_kill)
            return out, health.workers.ready_after_s
        finally:
            await service.stop()


def replacements(kills: int, spawn: bool) -> tuple[list[float], float | None]:
    """:func:`_replacements` in a child process of its own, so the start method and the
    forkserver of one measurement do not leak into the other."""
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_child, args=(child, kills, spawn))
    p.start()
    result = parent.recv()
    p.join()
    return result


def _child(conn: Connection, kills: int, spawn: bool) -> None:
    import logging

    logging.getLogger("auv_ppc").setLevel(logging.ERROR)  # the kills' warnings are expected
    conn.send(asyncio.run(_replacements(kills, spawn)))


def _fmt(xs: list[float]) -> str:
    return f"median {statistics.median(xs):.3f} s, min {min(xs):.3f}, max {max(xs):.3f} (n={len(xs)})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m auv_ppc.bench.workers", description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=3, help="auv-ppc serve launches (default 3)")
    ap.add_argument("--kills", type=int, default=5, help="workers killed per start method (default 5)")
    args = ap.parse_args(argv)

    from sim_core.simulate import warm_up

    t = time.perf_counter()
    warm_up()  # fills numba's cache if it is empty: every figure below is "once the cache exists"
    print(
        f"auv-ppc worker readiness ({os.cpu_count()} cores; cache checked in {time.perf_counter() - t:.1f} s)"
    )

    launches = [serve_ready() for _ in range(args.trials)]
    print("1. auv-ppc serve, launch -> 'workers ready' line:")
    print(f"   from the launch:      {_fmt([a for a, _ in launches])}")
    print(f"   pool's own figure:    {_fmt([b for _, b in launches])}  (from the first worker's start)")

    print("2. a SIGKILLed worker -> its replacement's Ready (2 workers, in-process service):")
    for name, spawn in (("forkserver (now)", False), ("spawn (before)", True)):
        times, first = replacements(args.kills, spawn)
        print(f"   {name:18s}   {_fmt(times)}; pool first ready after {first:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
