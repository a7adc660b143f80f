"""``python -m auv_ppc.bench.sim``: how fast the closed loop integrates, against baselines.

Prints, for (a) ``paper-case-1-k2000``:
  * our default integrator and the NOTES baseline (our Rosenbrock over the stiff first 0.5 s,
    then compiled fixed-step RK4 at 1e-6 s) timed over the same 50 s window in this run;
  * the same code with numba switched off (NUMBA_DISABLE_JIT=1, a subprocess) over the first
    2 s (the stiff start and the settling after it);
  * with ``--methods``, each integrator over 20 s, as printed and with the funnel shrunk
    early (the stiffer late regime);
  * the full 500 s run, and the same at 100x tighter tolerances, with the largest relative
    difference of the metrics between the two (the convergence check);
and for (b) every demo preset: wall time and real-time factor. Wall times exclude numba's
one-off compilation (a warm-up run compiles first). Figures, never assertions: this
machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

from sim_core import integrators as I
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.simulate import Simulation

WINDOW = 50.0  # s
CHECK_METRICS = (
    "settling_e_x",
    "settling_e_y",
    "settling_e_psi",
    "iae_norm",
    "ise_e_x",
    "ise_e_y",
    "ise_e_psi",
    "itae_e_x",
    "itae_e_y",
    "itae_e_psi",
    "final_e_x",
    "final_e_y",
    "min_funnel_margin",
)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(sim: Simulation, seconds: float) -> dict:
    t0 = time.perf_counter()
    sim.advance(seconds)
    return _row(sim, time.perf_counter() - t0)


def _row(sim: Simulation, wall: float) -> dict:
    st = sim.stats()
    return {
        "sim_s": sim.t,
        "wall_s": wall,
        "sim_s_per_wall_s": sim.t / wall if wall else None,
        "steps": st["steps"],
        "rhs_evals": st["rhs_evals"],
        "jacobians": st["jacobians"],
        "status": sim.status,
        "reason": sim.reason,
    }


def _warm_up() -> None:
    sc = with_overrides(load_preset("paper-case-1-k2000"), {"duration": 0.6})
    for method in ("auto", "rk4"):
        Simulation(with_overrides(sc, {"integrator.method": method, "integrator.h0": 1e-6})).run()


def ours_window(name: str, window: float) -> dict:
    sc = with_overrides(load_preset(name), {"duration": window})
    return _timed(Simulation(sc), window)


def baseline_window(name: str, window: float) -> dict:
    """Rosenbrock over [0, 0.5] s, then compiled RK4 at dt = 1e-6 s (the NOTES baseline)."""
    sc = with_overrides(
        load_preset(name), {"duration": window, "integrator.method": "rosenbrock", "integrator.h0": 1e-6}
    )
    sim = Simulation(sc)
    t0 = time.perf_counter()
    sim.advance(0.5)
    sim.method = I.METHOD_RK4
    sim.advance(window - 0.5)
    return _row(sim, time.perf_counter() - t0)


def interpreted_window(name: str, window: float) -> dict:
    """The same solver and RHS, interpreted (numba off), in a subprocess."""
    code = (
        "import json,time;from auv_ppc.bench.sim import ours_window;"
        f"print(json.dumps(ours_window({name!r}, {window!r})))"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def full_run(name: str, tighten: float = 1.0) -> tuple[dict, dict]:
    sc = load_preset(name)
    ig = sc.integrator
    if tighten != 1.0:
        sc = with_overrides(sc, {"integrator.rtol": ig.rtol / tighten, "integrator.atol": ig.atol / tighten})
    sim = Simulation(sc)
    row = _timed(sim, sc.duration)
    return row, sim.result().metrics


# the late regime: the paper's funnel at its final width from a few seconds on (mu = 0.5)
LATE = {f"funnel.{ax}.mu": 0.5 for ax in ("x", "y", "psi")}


def methods_table(name: str, window: float) -> list[dict]:
    """The adaptive integrators over the same window, early regime and late-regime proxy."""
    rows = []
    for label, extra in (("paper funnel", {}), ("funnel shrunk early (mu = 0.5)", LATE)):
        # Dormand-Prince alone is left out: through the violent start its explicit stability
        # limit holds the step near the inverse of a 1e9-1e10 1/s loop gain
        for method in ("auto", "rosenbrock"):
            sc = with_overrides(load_preset(name), {"duration": window, "integrator.method": method, **extra})
            row = _timed(Simulation(sc), window)
            rows.append({"regime": label, "method": method, **row})
    return rows


def _rel(a, b):
    if a is None or b is None:
        return None if a == b else float("inf")
    scale = max(abs(a), abs(b))
    return 0.0 if scale == 0 else abs(a - b) / scale


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m auv_ppc.bench.sim")
    ap.add_argument("--skip-baseline", action="store_true", help="skip the ~2 min RK4 baseline")
    ap.add_argument("--skip-full", action="store_true", help="skip the two 500 s runs")
    ap.add_argument(
        "--methods", action="store_true", help="also compare the integrators over a 20 s window (~1 min)"
    )
    ap.add_argument(
        "--interpreted-window",
        type=float,
        default=2.0,
        help="simulated seconds for the numba-off run (default 0.2)",
    )
    args = ap.parse_args(argv)
    name = "paper-case-1-k2000"
    print("warming up (numba compile) ... ", end="", flush=True)
    t0 = time.perf_counter()
    _warm_up()
    print(f"{time.perf_counter() - t0:.1f} s")
    report: dict = {"preset": name}

    print(f"\n(a) {name}")
    ours = ours_window(name, WINDOW)
    report["ours_window"] = ours
    print(
        f"  ours, [0, {WINDOW:g}] s: {ours['wall_s']:.2f} s wall, "
        f"{ours['sim_s_per_wall_s']:.1f} sim-s/wall-s, {ours['steps']} steps, "
        f"{ours['rhs_evals']} RHS calls"
    )
    if not args.skip_baseline:
        base = baseline_window(name, WINDOW)
        report["baseline_window"] = base
        print(
            f"  baseline (Rosenbrock 0.5 s + RK4 dt=1e-6), [0, {WINDOW:g}] s: "
            f"{base['wall_s']:.2f} s wall, {base['steps']} steps, {base['rhs_evals']} RHS "
            f"calls, {1e6 * base['wall_s'] / base['steps']:.2f} us/step, status "
            f"{base['status']}"
        )
        print(f"  speed-up over the baseline: {base['wall_s'] / ours['wall_s']:.1f}x")
        report["speedup_vs_baseline"] = base["wall_s"] / ours["wall_s"]
    w = args.interpreted_window
    interp = interpreted_window(name, w)
    comp = ours_window(name, w)
    report["interpreted"] = interp
    report["compiled_same_window"] = comp
    print(
        f"  numba off, [0, {w:g}] s: {interp['wall_s']:.2f} s wall vs compiled "
        f"{comp['wall_s']:.4f} s: {interp['wall_s'] / comp['wall_s']:.0f}x "
        f"(RHS calls {interp['rhs_evals']} vs {comp['rhs_evals']})"
    )
    report["speedup_vs_interpreted"] = interp["wall_s"] / comp["wall_s"]
    if not args.skip_full:
        full, m1 = full_run(name)
        tight, m2 = full_run(name, tighten=100.0)
        worst = max(((k, _rel(m1[k], m2[k])) for k in CHECK_METRICS), key=lambda kv: kv[1] or 0)
        report.update(full=full, tight=tight, worst_metric=worst)
        print(
            f"  full {load_preset(name).duration:g} s: {full['wall_s']:.1f} s wall, "
            f"{full['sim_s_per_wall_s']:.1f} sim-s/wall-s, {full['steps']} steps, "
            f"{full['rhs_evals']} RHS calls, status {full['status']}"
        )
        print(f"  at 100x tighter rtol/atol: {tight['wall_s']:.1f} s wall, {tight['steps']} steps")
        print(f"  largest relative metric difference: {worst[0]} {worst[1]:.2e}")
        for k in CHECK_METRICS:
            print(f"    {k:<20} {m1[k]!s:>24} {m2[k]!s:>24}")
    if args.methods:
        print("  integrators over [0, 20] s:")
        report["methods"] = methods_table(name, 20.0)
        for r in report["methods"]:
            print(
                f"    {r['regime']:<32} {r['method']:<11} {r['wall_s']:7.2f} s wall "
                f"{r['steps']:>9} steps {r['rhs_evals']:>10} RHS calls  {r['status']}"
            )
    print("\n(b) demo presets")
    report["demos"] = {}
    for demo in [n for n in preset_names() if n.startswith("demo-")]:
        sc = load_preset(demo)
        row = _timed(Simulation(sc), sc.duration)
        report["demos"][demo] = row
        print(
            f"  {demo:<22} {sc.duration:6.0f} s simulated in {row['wall_s']:.2f} s: "
            f"{row['sim_s_per_wall_s']:.0f}x real time, {row['steps']} steps, "
            f"{row['rhs_evals']} RHS calls, status {row['status']}"
        )
    print(f"\npeak resident memory of this process: {_rss_mb():.0f} MB")
    report["peak_rss_mb"] = _rss_mb()
    return 0


if __name__ == "__main__":
    sys.exit(main())
