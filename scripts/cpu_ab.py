"""CPU time of the same run on two versions of the code, in interleaved rounds.

The check of issue 21 that splitting the integrator made it no slower (and a tool for issue
26's speed-ups). Each round runs a preset's first ``--duration`` seconds, advanced in
``auv-ppc run``'s chunks, ``--repeat`` times in one process per version: each version in a
fresh process with its sources first on ``PYTHONPATH`` and a numba cache of its own, warmed
by an untimed run first, so no round compiles. The versions take turns at going first. A
run's figure is the CPU time (``time.process_time``) of the integration alone: on a machine
shared with other work, CPU time counts the others' load far less than wall time does, and
the interleaving spreads what remains over both versions. Prints every run, then each
version's median, minimum and maximum, new / old of the medians and of the minima, and the
ratio within each round (the two runs of a round are minutes apart at most, so the load
changes less between them than across the rounds): its median and its spread:

    python scripts/cpu_ab.py --old main --new . --preset paper-case-1-k2000 --duration 50
    python scripts/cpu_ab.py --old main --preset demo-circle --repeat 10 --rounds 9

A version is a directory holding the repository or a git revision, as for
scripts/preset_identity.py. Run it under ``nice`` on a machine others use.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from preset_identity import REPO, SIDES, checked_out, version_env  # noqa: E402

#: one timed run, in the version's process: prints {"cpu_s", "steps", "t"}
CHILD = """
import json, sys, time
from sim_core.presets import load_preset, with_overrides
from sim_core.simulate import Simulation, chunk_seconds, warm_up
name, duration, repeat = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
warm_up()
sc = with_overrides(load_preset(name), {"duration": duration})
cpu = 0.0
for _ in range(repeat):
    sim = Simulation(sc)
    c0 = time.process_time()
    while not sim.done:
        sim.advance(chunk_seconds(sc.duration))
    cpu += time.process_time() - c0
print(json.dumps({"cpu_s": cpu, "steps": sim.stats()["steps"], "t": sim.t}))
"""


def timed_run(tree: Path, cache: Path, preset: str, duration: float, repeat: int) -> dict[str, float]:
    """One run of ``preset`` with ``tree``'s code in a process of its own."""
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, preset, str(duration), str(repeat)],
        # one BLAS thread: OpenBLAS's idle workers spin for a while after a call, and that
        # CPU time (about 8 % of a 3 s run in one cachegrind count) varied from run to run
        env={**version_env(tree, cache), "OPENBLAS_NUM_THREADS": "1"},
        cwd=tree,
        capture_output=True,
        text=True,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{preset} in {tree} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    result: dict[str, float] = json.loads(proc.stdout.splitlines()[-1])
    return result


def _quartiles(values: list[float]) -> str:
    q1, _, q3 = statistics.quantiles(values, n=4)
    return f"{q1:.3f} .. {q3:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default="main", help="the reference version: a directory or a git revision")
    ap.add_argument("--new", default=str(REPO), help="the version timed against it")
    ap.add_argument("--preset", default="paper-case-1-k2000")
    ap.add_argument("--duration", type=float, default=50.0, help="simulated seconds from the start, s")
    ap.add_argument("--repeat", type=int, default=1, help="runs of the preset per process (short presets)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument(
        "--cache",
        type=Path,
        help="keep the numba caches here, so the next comparison of a version loads them (default: "
        "a temporary directory, compiled afresh); each version's sources get a directory of their own",
    )
    args = ap.parse_args(argv)
    cpu: dict[str, list[float]] = {side: [] for side in SIDES}
    with contextlib.ExitStack() as stack:
        work = args.cache or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cpu-ab-")))
        trees = {side: stack.enter_context(checked_out(getattr(args, side))) for side in SIDES}
        for side in SIDES:  # compiles into each version's cache (or loads it); not timed
            timed_run(trees[side], work, args.preset, min(args.duration, 0.01), 1)
        for r in range(args.rounds):
            for side in SIDES if r % 2 == 0 else SIDES[::-1]:
                run = timed_run(trees[side], work, args.preset, args.duration, args.repeat)
                cpu[side].append(run["cpu_s"])
                print(
                    f"round {r + 1} {side}: {run['cpu_s']:.3f} s CPU, {run['steps']:,.0f} steps", flush=True
                )
    print(f"{args.preset}, first {args.duration:g} s x {args.repeat}, {args.rounds} rounds, CPU time:")
    for side in SIDES:
        c = cpu[side]
        print(f"  {side}: median {statistics.median(c):.3f} s, min {min(c):.3f} s, max {max(c):.3f} s")
    medians = statistics.median(cpu["new"]) / statistics.median(cpu["old"])
    print(f"  new / old: {medians:.3f} (medians), {min(cpu['new']) / min(cpu['old']):.3f} (minima)")
    ratios = sorted(new / old for new, old in zip(cpu["new"], cpu["old"]))
    print(
        f"  new / old within a round: median {statistics.median(ratios):.3f}, "
        f"min {ratios[0]:.3f}, max {ratios[-1]:.3f}"
        + (f", quartiles {_quartiles(ratios)}" if len(ratios) >= 4 else "")
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
