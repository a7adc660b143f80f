"""``python -m auv_ppc.bench.sim``: how fast the closed loop integrates, the whole story.

Prints, with units, and writes as JSON with ``--json PATH``:

(1) start-up, each a fresh process, wall time from spawn to exit:
    ``python -c "import numpy, scipy, numba, pydantic"`` (median of 3);
    ``auv-ppc run --preset demo-sinusoid --duration 1`` with an empty numba cache
    (``NUMBA_CACHE_DIR`` a fresh directory: it compiles), then with that cache warm
    (median of 3); and warm run / bare imports (the target is 3x at most);
(2) ``paper-case-1-k2000`` over [0, 50] s: our default integrator in this process, the
    NOTES baseline (our Rosenbrock over the stiff first 0.5 s, then compiled fixed-step RK4
    at 1e-6 s) in this process, and the whole process ``auv-ppc run --preset
    paper-case-1-k2000 --duration 50`` with the warm cache; then the same code with numba
    off (``NUMBA_DISABLE_JIT=1``, a subprocess) over the first 2 s;
(3) the full 500 s: the whole process ``auv-ppc run --preset paper-case-1-k2000`` and the
    same run in this process (advanced in the CLI's 5 s chunks, so it takes the same
    steps), with steps, right-hand-side (RHS) calls, Jacobians and LU factorisations; the
    ratio whole process 500 s / baseline 50 s (the target is 1.15 at most); from snapshots
    of that run at 30, 40, 450 and 460 s, the work per simulated second over [30, 40] s and
    [450, 460] s; and the 500 s at 100x tighter rtol and atol, with the largest relative
    difference of the metrics between the two (the convergence check);
(4) ours against scipy's LSODA on the same RHS over [30, 40] s and [450, 460] s, each
    from the snapshot at its start, at the scenario's rtol and atol (and its h_max as
    LSODA's max_step): LSODA calls the compiled ``closed_loop`` through a Python wrapper and
    gets ``jac=`` a wrapper of the compiled analytic ``closed_loop_jacobian``
    (``--lsoda-without-jac``: also with LSODA's own finite differences). LSODA is
    ``scipy.integrate.LSODA``, the solver ``solve_ivp(method="LSODA")`` steps, driven step by
    step as ``solve_ivp`` drives it but without storing every step (millions of them over
    the late window). For each solver: wall time, steps, steps per simulated second, RHS
    calls, Jacobians, LUs, and the error at the window's end against a reference: our BDF at
    rtol 1e-10, atol 1e-12 from the same snapshot, itself checked against Dormand-Prince at
    the same tolerances. Errors are the integrators' own norm, the RMS over the 15 states of
    error / (atol + rtol |y_ref|) at the scenario's tolerances, so 1 is one tolerance;
(5) RHS cost: ns per ``closed_loop`` and per ``closed_loop_jacobian`` call, each timed in a
    compiled loop at the state of each window's start (median of 7 repeats), and the Python
    wrappers' cost per call as LSODA makes them; and the integrator's own cost per accepted
    step over each window: (integration wall time - RHS calls x ns/RHS - analytic Jacobians
    x ns/Jacobian) / steps;
(6) with ``--methods``, each adaptive integrator over 20 s, as printed and with the funnel
    shrunk early (the stiffer late regime); and every demo preset: wall time and real-time
    factor.

In-process wall times exclude numba's one-off compilation (a warm-up run compiles first);
whole-process ones include everything a user waits for. Figures, never assertions: this
machine is shared and noisy. ``--skip-startup``, ``--skip-baseline``, ``--skip-full``,
``--skip-lsoda`` leave out the slow parts, ``--full-duration`` shortens the "500 s" runs
(and the windows past it are left out), ``--lsoda-window`` sets the windows' length and
``--lsoda-max-wall`` stops an LSODA run after so many wall seconds. A summary ends the
output; it says so if sim_core's sources changed while the bench ran (a whole process
started after an edit compiles, and runs other code than this process).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import LSODA

from auv_ppc.bench.jacobian import jac_loop, rhs_loop
from sim_core import FloatArray, IntArray
from sim_core import integrators as I
from sim_core import layout as L
from sim_core.cache import code_digest
from sim_core.closed_loop import closed_loop
from sim_core.compiled import integrator_config
from sim_core.jacobian import closed_loop_jacobian
from sim_core.jsonsafe import json_safe
from sim_core.models import MODEL_CLOSED_LOOP
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Integrator, Scenario
from sim_core.simulate import Simulation

NAME = "paper-case-1-k2000"
WINDOW = 50.0  # s, the window of (2)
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
STARTUP_REPEATS = 3  # warm processes timed; the median is reported
IMPORTS = "import numpy, scipy, numba, pydantic"
WINDOW_STARTS = (30.0, 450.0)  # s: the early (funnel still shrinking) and late windows of (3)-(5)
REF_RTOL, REF_ATOL = 1e-10, 1e-12  # the reference of (4)
REF_BUDGET = 50_000_000  # accepted steps a reference may take over one window
RUN_BUDGET = 200_000_000  # accepted steps of one restarted run (Simulation's own budget)
COST_CALLS = 100_000  # calls per timed repeat in (5)
COST_REPEATS = 7
STATUS_WORDS = {
    I.ST_OK: "ok",
    I.ST_UNDERFLOW: "step underflow",
    I.ST_NONFINITE: "non-finite state",
    I.ST_EVENT: "stopped by the model (funnel or sway)",
    I.ST_MAX_STEPS: "step budget spent",
}
SIM_CORE_AT_IMPORT = code_digest()  # the digest of its sources (the compile cache's key)
# the solvers of (4), as printed and as keyed in the JSON report
OURS_RUN = "ours (auto), the run of (3)"
OURS_RESTART = "ours (auto), restarted here"
LSODA_JAC = "LSODA, jac = analytic"
LSODA_FD = "LSODA, finite-difference jac"


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- in-process runs ----------------------------------------------------------------------


def _timed(sim: Simulation, seconds: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    sim.advance(seconds)
    return _row(sim, time.perf_counter() - t0)


def _row(sim: Simulation, wall: float) -> dict[str, Any]:
    st = sim.stats()
    return {
        "sim_s": sim.t,
        "wall_s": wall,
        "sim_s_per_wall_s": sim.t / wall if wall else None,
        "steps": st["steps"],
        "rejected": st["rejected"],
        "rhs_evals": st["rhs_evals"],
        "jacobians": st["jacobians"],
        "analytic_jacobians": int(sim.ist[I.I_AJAC]),
        "lu": int(sim.ist[I.I_LU]),
        "status": sim.status,
        "reason": sim.reason,
    }


def _warm_up() -> None:
    sc = with_overrides(load_preset(NAME), {"duration": 0.6})
    for method in ("auto", "rk4"):
        Simulation(with_overrides(sc, {"integrator.method": method, "integrator.h0": 1e-6})).run()


def ours_window(name: str, window: float) -> dict[str, Any]:
    """The default integrator over [0, window], advanced in ``auv-ppc run``'s chunks, so that it
    takes the steps ``auv-ppc run --duration WINDOW`` takes."""
    sc = with_overrides(load_preset(name), {"duration": window})
    sim, wall, _ = snapshot_run(sc, window, [])
    return _row(sim, wall)


def baseline_window(name: str, window: float) -> dict[str, Any]:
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


def interpreted_window(name: str, window: float) -> dict[str, Any]:
    """The same solver and RHS, interpreted (numba off), in a subprocess."""
    code = (
        "import json,time;from auv_ppc.bench.sim import ours_window;"
        f"print(json.dumps(ours_window({name!r}, {window!r})))"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _tightened(sc: Scenario, tighten: float) -> Scenario:
    ig = sc.integrator
    return with_overrides(sc, {"integrator.rtol": ig.rtol / tighten, "integrator.atol": ig.atol / tighten})


def full_run(name: str, tighten: float = 1.0, duration: float | None = None) -> tuple[dict[str, Any], dict]:
    sc = load_preset(name)
    if duration is not None:
        sc = with_overrides(sc, {"duration": duration})
    if tighten != 1.0:
        sc = _tightened(sc, tighten)
    sim = Simulation(sc)
    row = _timed(sim, sc.duration)
    return row, sim.result().metrics


@dataclass(frozen=True)
class Snapshot:
    """A run's state and counters at one time: what a window starts or ends from."""

    t: float  # s
    y: FloatArray  # the state, a copy
    ist: IntArray  # the integrator's counters, a copy
    wall_s: float  # s, the run's integration wall time so far


def _snap(sim: Simulation) -> Snapshot:
    return Snapshot(t=sim.t, y=sim.y.copy(), ist=sim.ist.copy(), wall_s=sim.wall_s)


def cli_chunk(duration: float) -> float:
    """The chunk ``auv-ppc run`` advances by (its progress line is updated between chunks), s."""
    return max(1.0, duration / 100)


def snapshot_run(
    sc: Scenario, stop: float, snap_times: list[float]
) -> tuple[Simulation, float, list[Snapshot]]:
    """Run ``sc`` to ``stop`` in the CLI's chunks, also stopping at ``snap_times``.

    Returns the simulation, the wall time and a snapshot at each of ``snap_times`` reached.
    Snapshot times on the chunk grid (30, 40, 450, 460 s with 5 s chunks) leave the steps
    those of ``auv-ppc run``: a chunk's last step is shortened to end on the chunk's end.
    """
    sim = Simulation(sc)
    chunk = cli_chunk(sc.duration)
    grid = {min(stop, k * chunk) for k in range(1, int(math.ceil(stop / chunk)) + 1)}
    grid |= {t for t in snap_times if t <= stop}
    snaps = []
    t0 = time.perf_counter()
    for target in sorted(grid):
        if sim.done:
            break
        sim.advance(target - sim.t)
        if target in snap_times and abs(sim.t - target) < 1e-9:
            snaps.append(_snap(sim))
    return sim, time.perf_counter() - t0, snaps


def window_rates(a: Snapshot, b: Snapshot) -> dict[str, Any]:
    """Work between two snapshots of one run, in total and per simulated second."""
    span = b.t - a.t
    d = b.ist - a.ist
    counts = {
        "steps": int(d[I.I_STEPS]),
        "rejected": int(d[I.I_REJECTED]),
        "rhs_evals": int(d[I.I_RHS]),
        "jacobians": int(d[I.I_JAC]),
        "analytic_jacobians": int(d[I.I_AJAC]),
        "lu": int(d[I.I_LU]),
    }
    wall = b.wall_s - a.wall_s
    return {
        "t0": a.t,
        "t1": b.t,
        "wall_s": wall,
        **counts,
        "per_sim_s": {"wall_s": wall / span, **{k: v / span for k, v in counts.items()}},
        "method_at_end": _method_name(int(b.ist[I.I_SUB])),
    }


def _method_name(code: int) -> str:
    names = {I.METHOD_RK4: "rk4", I.METHOD_DOPRI: "dopri", I.METHOD_ROS: "rosenbrock", I.METHOD_BDF: "bdf"}
    return names.get(code, str(code))


# --- restarts from a snapshot: ours, the reference, LSODA ------------------------------------


def restart(
    sim: Simulation, snap: Snapshot, t_end: float, method: int, ig: Integrator, max_steps: int = RUN_BUDGET
) -> dict[str, Any]:
    """Integrate from ``snap`` to ``t_end`` with :func:`sim_core.integrators.advance` directly,
    from fresh integrator arrays (:func:`sim_core.integrators.start_arrays`, as Simulation has them)
    (nothing carried over from the run: no step size, history or method choice), no records."""
    y = snap.y.copy()
    cfg = integrator_config(ig, method, max_steps)
    run = I.start_arrays(method, ig.h0, L.N_STATE, L.N_AUX)
    ist = run.ist
    closed_loop(snap.t, y, sim.p, sim.tab, run.f0, run.aux)
    run.fst[I.F_HAVE_F0] = 1.0
    rec = I.RecordGrid(np.empty(0), np.empty((0, L.N_STATE)), np.empty((0, L.N_AUX)))
    t0 = time.perf_counter()
    status, t = I.advance(I.Problem(MODEL_CLOSED_LOOP, sim.p, sim.tab), snap.t, t_end, y, cfg, run, rec)
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "t_reached": t,
        "status": STATUS_WORDS.get(status, str(status)),
        "y": y,
        "steps": int(ist[I.I_STEPS]),
        "rejected": int(ist[I.I_REJECTED]),
        "rhs_evals": int(ist[I.I_RHS]),
        "jacobians": int(ist[I.I_JAC]),
        "lu": int(ist[I.I_LU]),
    }


class ScipyRhs:
    """The compiled closed loop as scipy calls a system: ``fun(t, y) -> dy/dt`` and
    ``jac(t, y) -> df/dy`` (a wrapper of the analytic ``closed_loop_jacobian``)."""

    def __init__(self, p: FloatArray, tab: FloatArray) -> None:
        self.p, self.tab = p, tab
        self.aux = np.empty(L.N_AUX)

    def fun(self, t: float, y: FloatArray) -> FloatArray:
        dy = np.empty(L.N_STATE)
        closed_loop(t, y, self.p, self.tab, dy, self.aux)
        return dy

    def jac(self, t: float, y: FloatArray) -> FloatArray:
        J = np.empty((L.N_STATE, L.N_STATE))
        closed_loop_jacobian(t, y, self.p, self.tab, J)
        return J


def lsoda(
    sim: Simulation,
    snap: Snapshot,
    t_end: float,
    ig: Integrator,
    with_jac: bool,
    max_wall_s: float = math.inf,
) -> dict[str, Any]:
    """scipy's LSODA from ``snap`` to ``t_end`` at ``ig``'s rtol, atol and h_max, stepped as
    ``solve_ivp`` steps it (one ``step()`` per internal step), keeping only the last state."""
    f = ScipyRhs(sim.p, sim.tab)
    solver = LSODA(
        f.fun,
        snap.t,
        snap.y.copy(),
        t_end,
        rtol=ig.rtol,
        atol=ig.atol,
        max_step=ig.h_max,
        jac=f.jac if with_jac else None,
    )
    # compiled (or loaded) before the timing: LSODA may first call jac many steps in
    f.fun(snap.t, snap.y)
    f.jac(snap.t, snap.y)
    steps = 0
    message = None
    t0 = time.perf_counter()
    while solver.status == "running":
        message = solver.step()
        steps += 1
        if time.perf_counter() - t0 > max_wall_s:
            message = f"stopped after {max_wall_s:g} s wall"
            break
    wall = time.perf_counter() - t0
    return {
        "wall_s": wall,
        "t_reached": float(solver.t),
        "status": "ok" if solver.status == "finished" else (message or solver.status),
        "y": np.asarray(solver.y).copy(),
        "steps": steps,
        "rhs_evals": int(solver.nfev),
        "jacobians": int(solver.njev),
        "lu": int(solver.nlu),
    }


def _reached(r: dict[str, Any], t_end: float) -> bool:
    return bool(r["t_reached"] >= t_end - 1e-9 * max(1.0, t_end))


def tol_error(y: FloatArray, y_ref: FloatArray, rtol: float, atol: float) -> dict[str, Any]:
    """``y - y_ref`` in tolerances: the RMS of (y - y_ref) / (atol + rtol |y_ref|), and its
    largest component."""
    q = (y - y_ref) / (atol + rtol * np.abs(y_ref))
    worst = int(np.argmax(np.abs(q)))
    return {
        "rms_tol": float(np.sqrt(np.mean(q * q))),
        "worst_state": L.STATE_NAMES[worst],
        "worst_tol": float(abs(q[worst])),
    }


# --- the RHS's cost ------------------------------------------------------------------------


def rhs_cost(
    t: float,
    y: FloatArray,
    p: FloatArray,
    tab: FloatArray,
    calls: int = COST_CALLS,
    repeats: int = COST_REPEATS,
) -> dict[str, float]:
    """ns per call of closed_loop and closed_loop_jacobian in a compiled loop, and of the
    Python wrappers LSODA calls; each the median of ``repeats``, the repeats interleaved so
    that all see the same machine load."""
    dy, aux = np.empty(L.N_STATE), np.empty(L.N_AUX)
    jac = np.empty((L.N_STATE, L.N_STATE))
    rhs_loop(1, t, y, p, tab, dy, aux)  # compile outside the timing
    jac_loop(1, t, y, p, tab, jac)
    f = ScipyRhs(p, tab)
    py_calls = max(1, calls // 20)
    rows: dict[str, list[float]] = {"rhs_ns": [], "jacobian_ns": [], "py_fun_ns": [], "py_jac_ns": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        rhs_loop(calls, t, y, p, tab, dy, aux)
        t1 = time.perf_counter()
        jac_loop(calls, t, y, p, tab, jac)
        t2 = time.perf_counter()
        for _ in range(py_calls):
            f.fun(t, y)
        t3 = time.perf_counter()
        for _ in range(py_calls):
            f.jac(t, y)
        t4 = time.perf_counter()
        rows["rhs_ns"].append((t1 - t0) / calls * 1e9)
        rows["jacobian_ns"].append((t2 - t1) / calls * 1e9)
        rows["py_fun_ns"].append((t3 - t2) / py_calls * 1e9)
        rows["py_jac_ns"].append((t4 - t3) / py_calls * 1e9)
    return {k: statistics.median(v) for k, v in rows.items()}


def overhead_per_step(win: dict[str, Any], cost: dict[str, float]) -> dict[str, float]:
    """The integrator's own time per accepted step over a window: what its wall time leaves
    after the RHS calls and the analytic Jacobians at their measured cost."""
    model_s = (win["rhs_evals"] * cost["rhs_ns"] + win["analytic_jacobians"] * cost["jacobian_ns"]) * 1e-9
    steps = max(1, win["steps"])
    return {
        "wall_per_step_us": win["wall_s"] / steps * 1e6,
        "model_per_step_us": model_s / steps * 1e6,
        "overhead_per_step_us": (win["wall_s"] - model_s) / steps * 1e6,
        "model_share": model_s / win["wall_s"] if win["wall_s"] else math.nan,
    }


# --- whole processes ---------------------------------------------------------------------


def same_sim_core() -> bool:
    """Whether sim_core's sources are still those this process imported. On a tree being
    edited they may not be: a new process then compiles, and runs other code."""
    return code_digest() == SIM_CORE_AT_IMPORT


def _other_code(whole: dict[str, Any]) -> str:
    return (
        "" if whole["same_sim_core"] else " (on sim_core sources edited since this process began: other code)"
    )


def cli() -> list[str]:
    """The ``auv-ppc`` console script beside this interpreter, or ``python -m auv_ppc``."""
    script = Path(sys.executable).parent / "auv-ppc"
    return [str(script)] if script.exists() else [sys.executable, "-m", "auv_ppc"]


def _spawn(cmd: list[str], env: dict[str, str]) -> tuple[float, str]:
    """Wall time from spawn to exit, s, and stdout; a failed process raises with its stderr."""
    t0 = time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {out.returncode}:\n{out.stderr[-2000:]}")
    return wall, out.stdout


def whole_process(args: list[str], env: dict[str, str]) -> dict[str, Any]:
    """``auv-ppc run ARGS`` timed from spawn to exit, with its JSON (status, stats, metrics)."""
    cmd = cli() + ["run", *args, "--no-progress"]
    before = same_sim_core()
    wall, stdout = _spawn(cmd, env)
    out = json.loads(stdout)
    return {
        "command": "auv-ppc run " + " ".join(args),
        "same_sim_core": before and same_sim_core(),
        "wall_s": wall,
        "status": out["status"],
        "t_end": out["t_end"],
        "stats": out["stats"],
        "metrics": out["metrics"],
    }


def startup(env: dict[str, str]) -> dict[str, Any]:
    """The start-up figures of (1); ``env`` holds the empty NUMBA_CACHE_DIR, warm after."""
    imports = [_spawn([sys.executable, "-c", IMPORTS], env)[0] for _ in range(STARTUP_REPEATS)]
    demo = ["--preset", "demo-sinusoid", "--duration", "1"]
    cold = whole_process(demo, env)
    runs = [whole_process(demo, env) for _ in range(STARTUP_REPEATS)]
    warm = [r["wall_s"] for r in runs]
    imp, w = statistics.median(imports), statistics.median(warm)
    return {
        "same_sim_core": cold["same_sim_core"] and all(r["same_sim_core"] for r in runs),
        "imports_s": imp,
        "imports_all_s": imports,
        "cold_run_s": cold["wall_s"],
        "warm_run_s": w,
        "warm_all_s": warm,
        "warm_over_imports": w / imp,
        "command": cold["command"],
    }


# --- the other tables ---------------------------------------------------------------------

# the late regime: the paper's funnel at its final width from a few seconds on (mu = 0.5)
LATE = {f"funnel.{ax}.mu": 0.5 for ax in ("x", "y", "psi")}


def methods_table(name: str, window: float) -> list[dict[str, Any]]:
    """The adaptive integrators over the same window, early regime and late-regime proxy."""
    rows = []
    for label, extra in (("paper funnel", {}), ("funnel shrunk early (mu = 0.5)", LATE)):
        # Dormand-Prince alone is left out: through the violent start its explicit stability
        # limit holds the step near the inverse of a 1e9-1e10 1/s loop gain
        for method in ("auto", "bdf", "rosenbrock"):
            sc = with_overrides(load_preset(name), {"duration": window, "integrator.method": method, **extra})
            row = _timed(Simulation(sc), window)
            rows.append({"regime": label, "method": method, **row})
    return rows


def _rel(a: float | None, b: float | None) -> float | None:
    if a is None or b is None:
        return None if a == b else float("inf")
    scale = max(abs(a), abs(b))
    return 0.0 if scale == 0 else abs(a - b) / scale


def _worst_metric(m1: dict, m2: dict) -> tuple[str, float | None]:
    return max(((k, _rel(m1[k], m2[k])) for k in CHECK_METRICS), key=lambda kv: kv[1] or 0)


def _work(r: dict[str, Any]) -> str:
    return (
        f"{r['steps']:,} steps, {r['rhs_evals']:,} RHS calls, {r['jacobians']:,} Jacobians, {r['lu']:,} LUs"
    )


# --- the sections ---------------------------------------------------------------------------


def section_startup(report: dict[str, Any], env: dict[str, str]) -> None:
    print("\n(1) start-up, fresh processes (wall time from spawn to exit)")
    print(
        f'  timing `python -c "{IMPORTS}"` x{STARTUP_REPEATS}, then the cold run (it compiles) ...',
        flush=True,
    )
    s = startup(env)
    report["startup"] = s
    print(f'  bare imports, `python -c "{IMPORTS}"`: {s["imports_s"]:.2f} s (median of {STARTUP_REPEATS})')
    print(f"  `{s['command']}`, empty numba cache (compiles): {s['cold_run_s']:.1f} s")
    print(f"  the same, cache warm: {s['warm_run_s']:.2f} s (median of {STARTUP_REPEATS}){_other_code(s)}")
    print(f"  warm run / bare imports: {s['warm_over_imports']:.2f}x (target <= 3x)")


def section_window(report: dict[str, Any], args: argparse.Namespace, env: dict[str, str]) -> None:
    print(f"\n(2) {NAME} over [0, {WINDOW:g}] s")
    ours = ours_window(NAME, WINDOW)
    report["ours_window"] = ours
    print(
        f"  ours (auto), in this process: {ours['wall_s']:.2f} s wall, "
        f"{ours['sim_s_per_wall_s']:.1f} simulated s per wall s; {_work(ours)}; status {ours['status']}"
    )
    if not args.skip_baseline:
        print("  the baseline takes about two minutes ...", flush=True)
        base = baseline_window(NAME, WINDOW)
        report["baseline_window"] = base
        print(
            f"  baseline (Rosenbrock over [0, 0.5] s, then RK4 at dt = 1e-6 s), in this process: "
            f"{base['wall_s']:.2f} s wall, {base['steps']:,} steps, {base['rhs_evals']:,} RHS calls, "
            f"{1e6 * base['wall_s'] / base['steps']:.2f} us/step, status {base['status']}"
        )
        report["speedup_vs_baseline"] = base["wall_s"] / ours["wall_s"]
        print(f"  ours is {report['speedup_vs_baseline']:.1f}x faster than the baseline")
    whole = whole_process(["--preset", NAME, "--duration", f"{WINDOW:g}"], env)
    report["whole_process_window"] = whole
    print(
        f"  whole process `{whole['command']}` (cache warm): {whole['wall_s']:.2f} s wall, "
        f"{whole['stats']['steps']:,} steps, status {whole['status']}; "
        f"whole process - in this process {whole['wall_s'] - ours['wall_s']:+.2f} s{_other_code(whole)}"
    )
    w = args.interpreted_window
    if w > 0:
        interp = interpreted_window(NAME, w)
        comp = ours_window(NAME, w)
        report["interpreted"] = interp
        report["compiled_same_window"] = comp
        report["speedup_vs_interpreted"] = interp["wall_s"] / comp["wall_s"]
        print(
            f"  numba off (NUMBA_DISABLE_JIT=1), [0, {w:g}] s: {interp['wall_s']:.2f} s wall against "
            f"{comp['wall_s']:.4f} s compiled: {report['speedup_vs_interpreted']:.0f}x "
            f"(RHS calls {interp['rhs_evals']:,} and {comp['rhs_evals']:,})"
        )


def section_full(
    report: dict[str, Any], args: argparse.Namespace, env: dict[str, str], snaps: dict[float, Snapshot]
) -> Simulation | None:
    """(3): the whole process and the in-process run (which takes the snapshots)."""
    sc = load_preset(NAME)
    duration = sc.duration if args.full_duration is None else args.full_duration
    sc = with_overrides(sc, {"duration": duration})
    W = args.lsoda_window
    snap_times = sorted({t for t0 in WINDOW_STARTS for t in (t0, t0 + W) if t0 + W <= duration})
    if args.skip_full and (args.skip_lsoda or not snap_times):
        return None
    stop = duration if not args.skip_full else max(snap_times)
    print(f"\n(3) {NAME}, {'the full' if not args.skip_full else 'the in-process run to'} {stop:g} s")
    full: dict[str, Any] = {"duration": duration}
    report["full"] = full
    whole = None
    if not args.skip_full:
        dur_args = [] if args.full_duration is None else ["--duration", f"{duration:g}"]
        print(f"  the whole process, `auv-ppc run --preset {NAME}` ...", flush=True)
        whole = whole_process(["--preset", NAME, *dur_args], env)
        full["whole_process"] = whole
        st = whole["stats"]
        print(
            f"  whole process `{whole['command']}` (cache warm): {whole['wall_s']:.1f} s wall, "
            f"{st['steps']:,} steps, {st['rhs_evals']:,} RHS calls, {st['jacobians']:,} Jacobians, "
            f"status {whole['status']}{_other_code(whole)}"
        )
        if "baseline_window" in report:
            ratio = whole["wall_s"] / report["baseline_window"]["wall_s"]
            full["whole_over_baseline_window"] = ratio
            print(
                f"  whole process {duration:g} s / baseline {WINDOW:g} s in this process: {ratio:.2f} "
                "(target <= 1.15)"
            )
    print(
        f"  the same run in this process, snapshots at {', '.join(f'{t:g}' for t in snap_times)} s ...",
        flush=True,
    )
    sim, wall, taken = snapshot_run(sc, stop, snap_times)
    snaps.update({s.t: s for s in taken})
    row = _row(sim, wall)
    full["in_process"] = row
    print(
        f"  in this process: {wall:.1f} s wall ({sim.wall_s:.1f} s integrating), to t = {sim.t:g} s, "
        f"{row['sim_s_per_wall_s']:.2f} simulated s per wall s; {_work(row)} "
        f"({row['analytic_jacobians']:,} analytic); {row['rejected']:,} rejected; status {row['status']}"
    )
    m1 = sim.result().metrics if sim.done else None  # None: the run stopped at the windows
    if whole is not None:
        print(f"  whole process - in this process: {whole['wall_s'] - wall:.1f} s (start-up, metrics, JSON)")
        if m1 is not None:
            worst = _worst_metric(m1, whole["metrics"])
            full["whole_vs_in_process_metric"] = worst
            same = "identical" if worst[1] == 0 else f"differ by up to {worst[1]:.1e} ({worst[0]})"
            print(f"  metrics of the whole process and of this process: {same}")
    windows = [(t0, t0 + W) for t0 in WINDOW_STARTS if t0 in snaps and t0 + W in snaps]
    if windows:
        print("  per simulated second, from the snapshots of this run:")
        print(
            f"    {'window':<14} {'wall ms':>9} {'steps':>10} {'rejected':>9} {'RHS calls':>11} "
            f"{'Jacobians':>10} {'LUs':>9}  method at the end"
        )
        full["windows"] = {}
        for a, b in windows:
            win = window_rates(snaps[a], snaps[b])
            full["windows"][f"{a:g}-{b:g}"] = win
            r = win["per_sim_s"]
            span = f"[{a:g}, {b:g}] s"
            print(
                f"    {span:<14} {1e3 * r['wall_s']:9.1f} "
                f"{r['steps']:10.0f} {r['rejected']:9.0f} {r['rhs_evals']:11.0f} {r['jacobians']:10.0f} "
                f"{r['lu']:9.0f}  {win['method_at_end']}"
            )
    if not args.skip_full and m1 is not None:
        print("  the same at 100x tighter rtol and atol ...", flush=True)
        tight, m2 = full_run(NAME, tighten=100.0, duration=duration)
        worst = _worst_metric(m1, m2)
        full.update(tight=tight, worst_metric=worst, metrics=m1, metrics_tight=m2)
        print(f"  at 100x tighter rtol and atol: {tight['wall_s']:.1f} s wall, {_work(tight)}")
        rel = "n/a" if worst[1] is None else f"{worst[1]:.2e}"
        print(f"  largest relative metric difference: {worst[0]} {rel}")
        print(f"    {'metric':<20} {'default':>24} {'100x tighter':>24}")
        for k in CHECK_METRICS:
            print(f"    {k:<20} {m1[k]!s:>24} {m2[k]!s:>24}")
    return sim


def section_lsoda(
    report: dict[str, Any], args: argparse.Namespace, sim: Simulation, snaps: dict[float, Snapshot]
) -> None:
    ig = sim.scenario.integrator
    W = args.lsoda_window
    windows = [(t0, t0 + W) for t0 in WINDOW_STARTS if t0 in snaps and t0 + W in snaps]
    if not windows:
        return
    print(f"\n(4) ours against scipy's LSODA, the same compiled RHS, rtol {ig.rtol:g}, atol {ig.atol:g}")
    print(
        "  LSODA: scipy.integrate.LSODA (what solve_ivp(method='LSODA') steps), max_step = h_max = "
        f"{ig.h_max:g} s, fun = a Python wrapper of closed_loop, jac = a wrapper of closed_loop_jacobian"
    )
    print(
        f"  errors at the window's end against our BDF at rtol {REF_RTOL:g}, atol {REF_ATOL:g} from the "
        "same snapshot: RMS over the states of error / (atol + rtol |y_ref|), in the scenario's tolerances"
    )
    ref_ig = ig.model_copy(update={"rtol": REF_RTOL, "atol": REF_ATOL})
    report["lsoda"] = {}
    for a, b in windows:
        s0, s1 = snaps[a], snaps[b]
        print(f"  [{a:g}, {b:g}] s, from the run's state at {a:g} s:")
        print("    the reference (BDF) and its check (Dormand-Prince) ...", flush=True)
        ref = restart(sim, s0, b, I.METHOD_BDF, ref_ig, REF_BUDGET)
        check = restart(sim, s0, b, I.METHOD_DOPRI, ref_ig, REF_BUDGET)
        ref_diff = tol_error(check["y"], ref["y"], ig.rtol, ig.atol)
        print(
            f"    reference, BDF at {REF_RTOL:g}: {ref['wall_s']:.1f} s wall, {ref['steps']:,} steps, "
            f"{ref['status']}; Dormand-Prince at {REF_RTOL:g} ({check['wall_s']:.1f} s, {check['steps']:,} "
            f"steps, {check['status']}) differs from it by {ref_diff['rms_tol']:.2e} "
            f"(worst {ref_diff['worst_state']}: {ref_diff['worst_tol']:.2e})"
        )
        win = window_rates(s0, s1)
        rows: list[tuple[str, dict[str, Any]]] = [
            (OURS_RUN, {**win, "y": s1.y, "status": "ok", "t_reached": s1.t}),
            (OURS_RESTART, restart(sim, s0, b, I.METHOD_AUTO, ig)),
        ]
        variants = [True, False] if args.lsoda_without_jac else [True]
        for with_jac in variants:
            label = LSODA_JAC if with_jac else LSODA_FD
            print(f"    {label}: a Python callback per call, this takes minutes ...", flush=True)
            rows.append((label, lsoda(sim, s0, b, ig, with_jac, args.lsoda_max_wall)))
        out: dict[str, Any] = {
            "t0": a,
            "t1": b,
            "reference": {k: v for k, v in ref.items() if k != "y"},
            "reference_check": {k: v for k, v in check.items() if k != "y"},
            "reference_check_diff": ref_diff,
        }
        print(
            f"    {'solver':<30} {'wall s':>8} {'steps':>10} {'steps/s':>9} {'RHS calls':>11} "
            f"{'Jacobians':>9} {'LUs':>8} {'error':>9}  worst state    status"
        )
        for label, r in rows:
            # an error at the window's end only where both got there
            err = (
                tol_error(r["y"], ref["y"], ig.rtol, ig.atol) if _reached(r, b) and _reached(ref, b) else None
            )
            error = (
                f"{err['rms_tol']:9.2e}  {err['worst_state']:<9} {err['worst_tol']:8.1e}"
                if err
                else f"{'n/a':>29}"
            )
            span = r["t_reached"] - a
            print(
                f"    {label:<30} {r['wall_s']:8.2f} {r['steps']:10,} {r['steps'] / span:9.0f} "
                f"{r['rhs_evals']:11,} {r['jacobians']:9,} {r['lu']:8,} {error}  {r['status']}"
            )
            out[label] = {**{k: v for k, v in r.items() if k not in ("y", "per_sim_s")}, "error": err}
        report["lsoda"][f"{a:g}-{b:g}"] = out


def section_cost(
    report: dict[str, Any], args: argparse.Namespace, sim: Simulation, snaps: dict[float, Snapshot]
) -> None:
    starts = [t0 for t0 in WINDOW_STARTS if t0 in snaps]
    if not starts:
        return
    W = args.lsoda_window
    print(f"\n(5) the RHS's cost (a compiled loop, median of {COST_REPEATS} x {COST_CALLS:,} calls)")
    report["cost"] = {}
    for t0 in starts:
        s = snaps[t0]
        cost = rhs_cost(s.t, s.y, sim.p, sim.tab)
        entry: dict[str, Any] = {"t": s.t, **cost}
        print(
            f"  at t = {s.t:g} s: closed_loop {cost['rhs_ns']:.0f} ns, closed_loop_jacobian "
            f"{cost['jacobian_ns']:.0f} ns ({cost['jacobian_ns'] / cost['rhs_ns']:.1f} RHS calls); "
            f"the Python wrappers LSODA calls: {cost['py_fun_ns'] / 1e3:.1f} us and "
            f"{cost['py_jac_ns'] / 1e3:.1f} us"
        )
        if t0 + W in snaps:
            win = window_rates(s, snaps[t0 + W])
            o = overhead_per_step(win, cost)
            entry["window"] = o
            print(
                f"    over [{t0:g}, {t0 + W:g}] s: {o['wall_per_step_us']:.2f} us per accepted step, "
                f"of which RHS and Jacobians {o['model_per_step_us']:.2f} us "
                f"({100 * o['model_share']:.0f} %), the integrator itself {o['overhead_per_step_us']:.2f} us"
            )
        report["cost"][f"{t0:g}"] = entry


def section_demos(report: dict[str, Any], args: argparse.Namespace) -> None:
    if args.methods:
        print("\n(6) the integrators over [0, 20] s:")
        report["methods"] = methods_table(NAME, 20.0)
        for r in report["methods"]:
            print(
                f"    {r['regime']:<32} {r['method']:<11} {r['wall_s']:7.2f} s wall "
                f"{r['steps']:>9,} steps {r['rhs_evals']:>11,} RHS calls  {r['status']}"
            )
    print("\n(6) demo presets, in this process")
    report["demos"] = {}
    for demo in [n for n in preset_names() if n.startswith("demo-")]:
        sc = load_preset(demo)
        row = _timed(Simulation(sc), sc.duration)
        report["demos"][demo] = row
        print(
            f"  {demo:<22} {sc.duration:6.0f} s simulated in {row['wall_s']:.2f} s: "
            f"{row['sim_s_per_wall_s']:.0f}x real time, {row['steps']:,} steps, "
            f"{row['rhs_evals']:,} RHS calls, status {row['status']}"
        )


def section_summary(report: dict[str, Any]) -> None:
    """The headline figures of whatever ran, each beside its target if it has one."""
    lines = []
    report["sim_core_changed"] = not same_sim_core()
    if report["sim_core_changed"]:
        lines.append("sim_core's sources changed while this ran: the figures mix two versions of it")
    if "startup" in report:
        lines.append(
            f"warm `auv-ppc run` / bare imports: {report['startup']['warm_over_imports']:.2f}x (<= 3x)"
        )
    if "speedup_vs_baseline" in report:
        lines.append(
            f"ours against the NOTES baseline over [0, {WINDOW:g}] s: "
            f"{report['speedup_vs_baseline']:.1f}x faster"
        )
    full = report.get("full", {})
    if "whole_over_baseline_window" in full:
        lines.append(
            f"whole process {full['duration']:g} s / baseline {WINDOW:g} s: "
            f"{full['whole_over_baseline_window']:.2f} (<= 1.15)"
        )
    if full.get("worst_metric") and full["worst_metric"][1] is not None:
        k, rel = full["worst_metric"]
        lines.append(f"100x tighter tolerances move the metrics by up to {rel:.1e} ({k})")
    for win in report.get("lsoda", {}).values():
        ours, other = win[OURS_RUN], win[LSODA_JAC]
        t0, t1 = win["t0"], win["t1"]
        # per simulated second: an LSODA run stopped by --lsoda-max-wall covers less
        ratio = (ours["t_reached"] - t0) / max(1e-12, other["t_reached"] - t0)
        line = (
            f"[{t0:g}, {t1:g}] s: LSODA (analytic jac) takes {ratio * other['wall_s'] / ours['wall_s']:.1f}x "
            f"our wall time and {ratio * other['steps'] / max(1, ours['steps']):.2f}x our steps, "
            "per simulated second"
        )
        if other["error"] and ours["error"]:
            line += (
                f", at {other['error']['rms_tol']:.2e} against our {ours['error']['rms_tol']:.2e} "
                "tolerances of error"
            )
        else:
            line += f" (LSODA: {other['status']}, to t = {other['t_reached']:g} s)"
        lines.append(line)
    if lines:
        print("\nsummary")
        for line in lines:
            print("  " + line)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m auv_ppc.bench.sim",
        description="How fast the closed loop integrates; the module docstring lists every figure.",
    )
    ap.add_argument("--skip-startup", action="store_true", help="skip (1), the start-up figures (~2 min)")
    ap.add_argument("--skip-baseline", action="store_true", help="skip the ~2 min RK4 baseline of (2)")
    ap.add_argument(
        "--skip-full",
        action="store_true",
        help="skip the whole-process and the 100x tighter full runs of (3); the in-process run "
        "then goes only as far as the windows of (4)",
    )
    ap.add_argument("--skip-lsoda", action="store_true", help="skip (4), the LSODA comparison (many minutes)")
    ap.add_argument(
        "--full-duration",
        type=float,
        default=None,
        help="simulated seconds of the 'full' runs of (3), for smoke tests (default: the preset's 500 s)",
    )
    ap.add_argument(
        "--lsoda-window",
        type=float,
        default=10.0,
        help="simulated seconds of each window of (3)-(5), from 30 s and from 450 s (default 10)",
    )
    ap.add_argument(
        "--lsoda-without-jac",
        action="store_true",
        help="in (4), also run LSODA with its own finite-difference Jacobian (slower still)",
    )
    ap.add_argument(
        "--lsoda-max-wall",
        type=float,
        default=math.inf,
        help="wall seconds after which an LSODA run is stopped where it is (default: none)",
    )
    ap.add_argument(
        "--methods", action="store_true", help="also compare the integrators over a 20 s window (~1 min)"
    )
    ap.add_argument(
        "--interpreted-window",
        type=float,
        default=2.0,
        help="simulated seconds of the numba-off run of (2); 0 skips it (default 2)",
    )
    ap.add_argument("--json", metavar="PATH", help="also write every figure to PATH as JSON")
    args = ap.parse_args(argv)
    report: dict[str, Any] = {"preset": NAME, "argv": sys.argv[1:] if argv is None else argv}
    print("warming up (numba compile, this process) ... ", end="", flush=True)
    t0 = time.perf_counter()
    _warm_up()
    print(f"{time.perf_counter() - t0:.1f} s")
    # the whole processes share one numba cache: (1)'s, empty at first, or without (1) the
    # default one, which the warm-up above has just filled for this version of sim_core
    cache = Path(tempfile.mkdtemp(prefix="auv-ppc-bench-numba-")) if not args.skip_startup else None
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)} if cache else dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    snaps: dict[float, Snapshot] = {}
    try:
        if cache is not None:
            section_startup(report, env)
        section_window(report, args, env)
        sim = section_full(report, args, env, snaps)
        if sim is not None:
            if not args.skip_lsoda:
                section_lsoda(report, args, sim, snaps)
            section_cost(report, args, sim, snaps)
        section_demos(report, args)
        section_summary(report)
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
    print(f"\npeak resident memory of this process: {_rss_mb():.0f} MB")
    report["peak_rss_mb"] = _rss_mb()
    if args.json:
        Path(args.json).write_text(json.dumps(json_safe(report), indent=2) + "\n")
        print(f"report written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
