"""How fast studies run: ``python -m studies.bench [--samples 1000] [--duration S]``.

A Monte Carlo study of demo-sinusoid (masses +-10 % per axis, current speed and direction
drawn), run four ways, each into a fresh store (nothing resumed):

1. bare: a few samples simulated in this process, one after another (the cost of a sample
   without any engine);
2. the local engine (a process pool, one worker per CPU);
3. a Dask ``LocalCluster`` with 2 worker processes (one thread each), then with 1: the
   speed-up of two workers over one;

then each engine's overhead per sample against the bare cost, and the memory (RSS of this
process and its workers) at a tenth of the samples and at the end: flat when results stream.
Figures, not assertions; the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from sim_core.simulate import simulate_chunked, warm_up
from studies.engines import DaskEngine, LocalEngine, cpu_count
from studies.runner import run_study
from studies.spec import Study
from studies.store import StudyStore


def spec(samples: int, duration: float | None) -> Study:
    base: dict[str, Any] = {"preset": "demo-sinusoid"}
    if duration is not None:
        base["set"] = {"duration": duration}
    return Study.model_validate(
        {
            "base": base,
            "axes": {
                "vehicle.mass_scale.0": {"uniform": [0.9, 1.1]},
                "vehicle.mass_scale.1": {"uniform": [0.9, 1.1]},
                "vehicle.mass_scale.2": {"uniform": [0.9, 1.1]},
                "disturbance.speed": {"uniform": [0.0, 0.3]},
                "disturbance.direction": {"uniform": [0.0, 3.14159]},
            },
            "samples": samples,
            "seed": 2026,
            "name": "bench",
        }
    )


def rss_mib() -> float:
    """RSS of this process and all its children, MiB."""
    me = psutil.Process()
    total: int = me.memory_info().rss
    for child in me.children(recursive=True):
        try:
            total += child.memory_info().rss
        except psutil.Error:
            pass
    return total / 2**20


def timed(study: Study, engine: Any, where: Path) -> tuple[float, float, float, int]:
    """(wall s, RSS MiB at a tenth of the samples, RSS MiB at the end, samples held)."""
    marks: dict[str, float] = {}
    tenth = max(1, study.n_samples // 10)

    def on_sample(index: int, values: Any, kpis: Any, stored: int, total: int) -> None:
        if stored == tenth:
            marks["tenth"] = rss_mib()

    with StudyStore(where) as store:
        t0 = time.perf_counter()
        sid = run_study(study, store, engine, on_sample=on_sample)
        wall = time.perf_counter() - t0
        end = rss_mib()
        held = sum(1 for _, _, kp in store.samples(sid) if kp["held"])
    return wall, marks.get("tenth", end), end, held


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=1000, help="Monte Carlo samples (default: %(default)s)")
    ap.add_argument(
        "--duration", type=float, default=None, help="simulated s per sample (default: the preset's 250)"
    )
    ap.add_argument("--bare", type=int, default=10, help="samples run bare in process (default: %(default)s)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask runs (default: run them)")
    args = ap.parse_args(argv)
    study = spec(args.samples, args.duration)
    n = study.n_samples
    tmp = Path(tempfile.mkdtemp(prefix="auv-ppc-study-bench-"))
    print(
        f"demo-sinusoid Monte Carlo, {n} samples of {study.base_scenario().duration:g} s, {cpu_count()} CPUs"
    )

    warm_up()
    t0 = time.perf_counter()
    for k in range(args.bare):
        simulate_chunked(study.scenario(k))
    bare = (time.perf_counter() - t0) / args.bare
    print(
        f"bare in process: {bare:.3f} s a sample (mean of {args.bare}); load average {os.getloadavg()[0]:.2f}"
    )

    def report(label: str, wall: float, rss10: float, rss: float, held: int, workers: int) -> None:
        overhead = wall * workers / n - bare
        print(
            f"{label}: {wall:.1f} s wall, {n / wall:.1f} samples/s, {held} of {n} held; overhead "
            f"{1000 * overhead:+.1f} ms a sample ({workers} workers x wall / samples - bare); "
            f"RSS {rss10:.0f} MiB at {n // 10} samples, {rss:.0f} MiB at {n}; "
            f"load average after it {os.getloadavg()[0]:.2f}"
        )

    local = LocalEngine()
    t0 = time.perf_counter()
    local.start()
    start = time.perf_counter() - t0
    wall, r10, r, held = timed(study, local, tmp / "local.sqlite3")
    local.close()
    report(
        f"local engine, {local.workers} workers (started in {start:.1f} s)", wall, r10, r, held, local.workers
    )

    if not args.no_dask:
        from distributed import Client, LocalCluster

        walls = {}
        for workers in (2, 1):
            t0 = time.perf_counter()
            with (
                LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                Client(cluster) as client,
            ):
                engine = DaskEngine(client=client)
                start = time.perf_counter() - t0
                wall, r10, r, held = timed(study, engine, tmp / f"dask{workers}.sqlite3")
                walls[workers] = wall
                report(
                    f"dask LocalCluster, {workers} worker(s) (started in {start:.1f} s)",
                    wall,
                    r10,
                    r,
                    held,
                    workers,
                )
        print(f"dask speed-up, 2 workers over 1: {walls[1] / walls[2]:.2f}x")
    peak = psutil.Process().memory_info()
    print(f"this process at the end: RSS {peak.rss / 2**20:.0f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
