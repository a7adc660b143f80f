"""``python -m auv_ppc.bench.jacobian``: the analytic Jacobian's cost in right-hand-side calls.

For states of real runs (``paper-case-1-k2000`` advanced 0.001 s, 1 s and 30 s, and the
comparison law at 30 s), prints ns per ``closed_loop`` call, ns per ``closed_loop_jacobian``
call and their ratio; a forward-difference Jacobian costs N_STATE = 15 right-hand-side calls
(plus the one at y, which an integrator has already). Both are called from a compiled loop,
so the figures hold no Python call overhead; each is the best of several repeats (this
machine is shared and noisy). Figures, never assertions.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sim_core import FloatArray, jit
from sim_core import layout as L
from sim_core.closed_loop import closed_loop
from sim_core.jacobian import closed_loop_jacobian
from sim_core.presets import load_preset
from sim_core.simulate import Simulation


@jit
def rhs_loop(  # also timed by auv_ppc.bench.sim
    n: int, t: float, y: FloatArray, p: FloatArray, tab: FloatArray, dy: FloatArray, aux: FloatArray
) -> float:
    acc = 0.0
    for _ in range(n):
        closed_loop(t, y, p, tab, dy, aux)
        acc += dy[L.R]
    return acc


@jit
def jac_loop(n: int, t: float, y: FloatArray, p: FloatArray, tab: FloatArray, jac: FloatArray) -> float:
    acc = 0.0
    for _ in range(n):
        closed_loop_jacobian(t, y, p, tab, jac)
        acc += jac[L.R, L.R]
    return acc


def _best_pair_ns(
    n: int, repeats: int, t: float, y: FloatArray, p: FloatArray, tab: FloatArray
) -> tuple[float, float]:
    """Best ns per call of (closed_loop, closed_loop_jacobian), the repeats interleaved so that
    both see the same machine load."""
    dy, aux = np.empty(L.N_STATE), np.empty(L.N_AUX)
    jac = np.empty((L.N_STATE, L.N_STATE))
    best_rhs = best_jac = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        rhs_loop(n, t, y, p, tab, dy, aux)
        t1 = time.perf_counter()
        jac_loop(n, t, y, p, tab, jac)
        t2 = time.perf_counter()
        best_rhs = min(best_rhs, (t1 - t0) / n * 1e9)
        best_jac = min(best_jac, (t2 - t1) / n * 1e9)
    return best_rhs, best_jac


def states() -> list[tuple[str, float, FloatArray, FloatArray, FloatArray]]:
    """(label, t, y, p, tab) of the benchmarked states."""
    out = []
    sim = Simulation(load_preset("paper-case-1-k2000"))
    for target in (0.001, 1.0, 30.0):
        sim.advance(target - sim.t)
        out.append((f"paper-case-1-k2000 at t = {sim.t:g} s", sim.t, sim.y.copy(), sim.p, sim.tab))
    sim = Simulation(load_preset("paper-case-1-k2000-com"))
    sim.advance(30.0)
    out.append((f"paper-case-1-k2000-com at t = {sim.t:g} s", sim.t, sim.y.copy(), sim.p, sim.tab))
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--calls", type=int, default=200_000, help="calls per timed repeat")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    rows = states()
    _, t, y, p, tab = rows[0]
    _best_pair_ns(1, 1, t, y, p, tab)  # compile outside the timing
    print(f"{'state':42s} {'ns/RHS':>8s} {'ns/Jacobian':>12s} {'ratio':>6s}  (forward differences: 15 RHS)")
    for label, t, y, p, tab in rows:
        ns_rhs, ns_jac = _best_pair_ns(args.calls, args.repeats, t, y, p, tab)
        print(f"{label:42s} {ns_rhs:8.0f} {ns_jac:12.0f} {ns_jac / ns_rhs:6.2f}")


if __name__ == "__main__":
    main()
