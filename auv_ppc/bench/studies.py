"""How fast studies run: ``python -m auv_ppc.bench.studies [--samples 1000] [--duration S]``.

A Monte Carlo study of demo-sinusoid (masses +-10 % per axis, current speed and direction
drawn), run four ways, each into a fresh store (nothing resumed):

1. bare: a few samples simulated in this process, one after another (the cost of a sample
   without any engine), as CPU time (robust to other jobs on the machine) and wall time;
2. the local engine (a process pool, one worker per CPU);
3. a Dask ``LocalCluster`` with 2 worker processes (one thread each, the workers' profiler
   off and the cluster's monitors less frequent: :data:`QUIET_DASK`), then with 1: the
   speed-up of two workers over one;

then each engine's overhead per sample against the bare cost, two ways: wall (workers x
wall / samples - bare wall: it holds what other jobs took of the cores) and CPU (the CPU
time of this process and of every worker during the study / samples - bare CPU: what the
engine itself spends, whatever the load); and the memory (RSS of this process and its
workers) at the 100th sample (a tenth of fewer) and at the end: flat when results stream.
The load average (1, 5, 15 min) is printed before and after, so the figures can be read.
Figures, not assertions; the machine may be shared. Engines are started (and their
compiled simulation loaded) before their clock starts.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auv_ppc.bench.common import load_average, rss_mib, tree_cpu_s, tree_rss_mib
from sim_core.simulate import simulate_chunked, warm_up
from studies.engines import DaskEngine, LocalEngine, cpu_count
from studies.kpis import sample_kpis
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


#: Dask settings for a cluster of compute-bound tasks on a small machine. The workers'
#: statistical profiler samples the running thread every 10 ms (~4 % of a sample's CPU, for
#: a profile nobody reads here); the system monitors (for the dashboard), the nannies' memory
#: checks and the event-loop tick, at their defaults, cost an idle 2-worker LocalCluster
#: ~65 ms of CPU a second (~3 % of this machine), ~20 ms at these intervals
QUIET_DASK = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.tick.interval": "200ms",
}


@dataclass
class Timing:
    """One engine's run of the study."""

    wall: float  # s
    cpu: float  # s, this process and its workers over the study
    rss_mark: float  # MiB at the mark sample
    rss_end: float  # MiB at the end
    mark: int  # the sample count rss_mark was taken at
    held: int


def timed(study: Study, engine: Any, where: Path) -> Timing:
    """Run ``study`` on ``engine`` into a fresh store at ``where``."""
    n = study.n_samples
    mark = max(1, min(100, n // 10))
    marks: dict[str, float] = {}

    def on_sample(index: int, values: Any, kpis: Any, stored: int, total: int) -> None:
        if stored == mark:
            marks["rss"] = tree_rss_mib(os.getpid())

    with StudyStore(where) as store:
        cpu0 = tree_cpu_s(os.getpid())
        t0 = time.perf_counter()
        sid = run_study(study, store, engine, on_sample=on_sample)
        wall = time.perf_counter() - t0
        cpu1 = tree_cpu_s(os.getpid())
        end = tree_rss_mib(os.getpid())
        held = sum(1 for _, _, kp in store.samples(sid) if kp["held"])
    # a process alive at the end counts from 0 if it started during the study (a replaced
    # worker); one that ended during it is not seen (none does unless a worker died)
    cpu = sum(c - cpu0.get(pid, 0.0) for pid, c in cpu1.items())
    return Timing(wall, cpu, marks.get("rss", end), end, mark, held)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m auv_ppc.bench.studies",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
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
    print(f"before: {load_average()}")
    print(
        f"demo-sinusoid Monte Carlo, {n} samples of {study.base_scenario().duration:g} s, {cpu_count()} CPUs"
    )

    warm_up()
    c0, t0 = time.process_time(), time.perf_counter()
    for k in range(args.bare):
        sample_kpis(simulate_chunked(study.scenario(k)))
    bare_cpu = (time.process_time() - c0) / args.bare
    bare = (time.perf_counter() - t0) / args.bare
    print(
        f"bare in process (mean of {args.bare}): {1000 * bare_cpu:.1f} ms CPU a sample, "
        f"{1000 * bare:.1f} ms wall; {load_average()}"
    )

    def report(label: str, r: Timing, workers: int) -> None:
        wall_over = r.wall * workers / n - bare
        cpu_over = r.cpu / n - bare_cpu
        print(
            f"{label}: {r.wall:.3g} s wall, {n / r.wall:.1f} samples/s, {r.held} of {n} held; "
            f"overhead a sample {1000 * wall_over:+.1f} ms wall ({workers} workers x wall / samples"
            f" - bare), {1000 * cpu_over:+.1f} ms CPU ({r.cpu:.3g} s CPU / samples - bare); "
            f"RSS {r.rss_mark:.0f} MiB at {r.mark} samples, {r.rss_end:.0f} MiB at {n}; "
            f"after it {load_average()}"
        )

    local = LocalEngine()
    t0 = time.perf_counter()
    local.start()
    start = time.perf_counter() - t0
    r = timed(study, local, tmp / "local.sqlite3")
    local.close()
    report(f"local engine, {local.workers} workers (started in {start:.1f} s)", r, local.workers)

    if not args.no_dask:
        import dask
        from distributed import Client, LocalCluster

        walls = {}
        for workers in (2, 1):
            t0 = time.perf_counter()
            with (
                dask.config.set(QUIET_DASK),  # before the workers start: they take it from here
                LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
                ) as cluster,
                Client(cluster) as client,
            ):
                engine = DaskEngine(client=client)
                start = time.perf_counter() - t0
                r = timed(study, engine, tmp / f"dask{workers}.sqlite3")
                walls[workers] = r.wall
                report(f"dask LocalCluster, {workers} worker(s) (started in {start:.1f} s)", r, workers)
        print(f"dask speed-up, 2 workers over 1: {walls[1] / walls[2]:.2f}x")
    print(f"this process at the end: RSS {rss_mib(os.getpid()):.0f} MiB; after: {load_average()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
