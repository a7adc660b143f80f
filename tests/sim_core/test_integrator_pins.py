"""Every integrator method pinned bit for bit on short closed-loop runs.

Each case is a preset shortened with a ``duration`` override (and a few other overrides), run
through :class:`~sim_core.simulate.Simulation` as the product runs it. A case is pinned by
its status, end cause, end time (as ``float.hex``), solver counters, and two SHA-256
digests: of the recorded rows (every column of ``COLUMNS``, float64 bytes, so -0.0 and NaN
payloads count) and of everything the integrator carries between chunks (``y``, ``ist``,
``fst``, ``f0``, ``aux``, ``hist``). Together the cases reach every method (rk4, dopri,
rosenbrock, bdf, auto with its hand-overs), a gain change between chunks (which restarts
the BDF history) and every ending advance can report (completed, the model's stop test,
step underflow, a non-finite state, the step budget).

The pins were computed on main at 0bbde7b, before the integrator was split into one stepper
per method; the row digests again at 097889d, the last commit before the split was merged,
as the rows had gained the sway_mismatch column (the split's code gives the same table).
Any refactor of ``sim_core/integrators.py`` must keep them. A change meant to alter the
numerics regenerates them, and says so in its commit:
``python tests/sim_core/test_integrator_pins.py`` prints the ``PINS`` table of the sim_core
it imports (put another tree first with ``PYTHONPATH=TREE`` to pin that tree's code).
"""

from __future__ import annotations

import hashlib
import importlib
from typing import Any, NamedTuple

import numpy as np
import pytest

from sim_core import COLUMNS, Simulation
from sim_core.presets import load_preset, with_overrides

# the module, not the function sim_core re-exports under the same name
simulate_module = importlib.import_module("sim_core.simulate")


class Case(NamedTuple):
    preset: str
    overrides: dict[str, Any]  # applied with presets.with_overrides; always a duration
    chunk: float | None = None  # s per Simulation.advance call; None: one call
    gains_at: float | None = None  # s: set_gains(**GAIN_CHANGE) once t reaches this
    step_budget: int | None = None  # simulate._STEP_BUDGET for the run (default: as is)


GAIN_CHANGE = {"K2": 1500.0}

CASES = {
    # auto on the violent start: Rosenbrock, then Dormand-Prince and BDF hand-overs (9
    # switches in 3 s), in chunks, with a gain change between two of them
    "auto-k2000-chunked": Case("paper-case-1-k2000", {"duration": 3.0}, chunk=0.5, gains_at=1.5),
    "bdf-k2000": Case("paper-case-1-k2000", {"duration": 0.3, "integrator.method": "bdf"}),
    "rosenbrock-k2000": Case("paper-case-1-k2000", {"duration": 0.3, "integrator.method": "rosenbrock"}),
    # RK4 at 1e-7 s through the start: the state becomes non-finite
    "rk4-k2000-nonfinite": Case(
        "paper-case-1-k2000",
        {"duration": 0.005, "integrator.method": "rk4", "integrator.h0": 1e-7},
    ),
    "rk4-sinusoid": Case(
        "demo-sinusoid", {"duration": 2.0, "integrator.method": "rk4", "integrator.h0": 1e-3}
    ),
    "dopri-sinusoid": Case("demo-sinusoid", {"duration": 5.0, "integrator.method": "dopri"}),
    "rosenbrock-sinusoid": Case("demo-sinusoid", {"duration": 5.0, "integrator.method": "rosenbrock"}),
    "bdf-sinusoid-chunked": Case(
        "demo-sinusoid", {"duration": 5.0, "integrator.method": "bdf"}, chunk=1.0, gains_at=2.0
    ),
    "auto-sinusoid-chunked": Case("demo-sinusoid", {"duration": 5.0}, chunk=1.0),
    "auto-com": Case("paper-case-1-com", {"duration": 1.0}),
    # the model's stop test: the sway mismatch reaches K2 at t = 24.259 s
    "auto-case1-sway": Case("paper-case-1", {"duration": 30.0}),
    "auto-k2000-underflow": Case("paper-case-1-k2000", {"duration": 0.3, "integrator.h_min": 1e-7}),
    "bdf-k2000-underflow": Case(
        "paper-case-1-k2000",
        {"duration": 0.3, "integrator.method": "bdf", "integrator.h_min": 1e-5},
    ),
    "auto-sinusoid-budget": Case("demo-sinusoid", {"duration": 5.0}, step_budget=300),
}


def run_case(case: Case) -> dict[str, Any]:
    """The pinned facts of one run of ``case`` (what PINS holds)."""
    sc = with_overrides(load_preset(case.preset), case.overrides)
    sim = Simulation(sc)
    gains_pending = case.gains_at is not None
    while not sim.done:
        sim.advance(sc.duration if case.chunk is None else case.chunk)
        if gains_pending and case.gains_at is not None and sim.t >= case.gains_at - 1e-12:
            sim.set_gains(**GAIN_CHANGE)
            gains_pending = False
    result = sim.result()
    rows = np.column_stack([result.data[c] for c in COLUMNS]).astype(np.float64, copy=False)
    carried = (sim.y, sim.ist, sim.fst, sim.f0, sim.aux, sim.hist)
    stats = {k: v for k, v in result.stats.items() if k != "wall_s"}
    return {
        "status": result.status,
        "end_cause": None if result.end_cause is None else result.end_cause.value,
        "t_end": float(result.t_end).hex(),
        "rows": int(rows.shape[0]),
        "stats": stats,
        "rows_sha256": hashlib.sha256(np.ascontiguousarray(rows).tobytes()).hexdigest(),
        "carried_sha256": hashlib.sha256(
            b"".join(np.ascontiguousarray(a).tobytes() for a in carried)
        ).hexdigest(),
    }


def _run_with_budget(case: Case) -> dict[str, Any]:
    if case.step_budget is None:
        return run_case(case)
    saved = simulate_module._STEP_BUDGET
    simulate_module._STEP_BUDGET = case.step_budget
    try:
        return run_case(case)
    finally:
        simulate_module._STEP_BUDGET = saved


# computed on 0bbde7b with `python tests/sim_core/test_integrator_pins.py`
PINS: dict[str, dict[str, Any]] = {
    "auto-case1-sway": {
        "status": "diverged",
        "end_cause": "sway_mismatch",
        "t_end": "0x1.84256f4e532e2p+4",
        "rows": 2426,
        "stats": {
            "steps": 24413,
            "rejected": 7743,
            "rhs_evals": 189936,
            "jacobians": 149,
            "method_switches": 11,
        },
        "rows_sha256": "1109dd598609167dd30fc65c52e763bd784ec845ab487b6a368bcd4a30b13735",
        "carried_sha256": "e0e3c7abd8b47f57cc593e5a92b885244e4312168ab5d2d6b3d6b8f6f3bcfd43",
    },
    "auto-com": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.0000000000000p+0",
        "rows": 101,
        "stats": {"steps": 450, "rejected": 98, "rhs_evals": 1515, "jacobians": 107, "method_switches": 1},
        "rows_sha256": "84b543232488ce4dcc5f89907e3c81a8c4e62272a4927377f340b8c27393b4f4",
        "carried_sha256": "413e52082cf4ee0ce68bff38b5c9561afb412e52f1b576e03c4690becbb2176e",
    },
    "auto-k2000-chunked": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.8000000000000p+1",
        "rows": 301,
        "stats": {"steps": 1284, "rejected": 238, "rhs_evals": 4277, "jacobians": 146, "method_switches": 9},
        "rows_sha256": "4776e793779f7800be9a9eca51a321ec917d7d5f0c396ac6a6ddad1628ee836b",
        "carried_sha256": "b48536d82c2b1a7b2eb84f5a8c6c73d78b7208a799392cc46a33f03f84b829ca",
    },
    "auto-k2000-underflow": {
        "status": "diverged",
        "end_cause": "step_underflow",
        "t_end": "0x1.b4d7e55616182p-15",
        "rows": 1,
        "stats": {"steps": 98, "rejected": 20, "rhs_evals": 258, "jacobians": 22, "method_switches": 0},
        "rows_sha256": "e493710efd6ecafa2d2ee26d941a95a7bf3f5bd58d3915f3d735b8d43c7197bd",
        "carried_sha256": "9893748fea76a22447af2f720b3b96625c6c9a971bf87e892793a7f82db562cd",
    },
    "auto-sinusoid-budget": {
        "status": "diverged",
        "end_cause": "step_budget",
        "t_end": "0x1.0368748083d2ap+2",
        "rows": 406,
        "stats": {"steps": 300, "rejected": 2, "rhs_evals": 1776, "jacobians": 7, "method_switches": 1},
        "rows_sha256": "27c789d6772d474a76b4c8079cb7e47c665c8c90b58ef773fecd0b820f734738",
        "carried_sha256": "c55333434ba2dc718acac1b0201ea1efb0f322bf631f4659b2fbc679cc9a33f6",
    },
    "auto-sinusoid-chunked": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.4000000000000p+2",
        "rows": 501,
        "stats": {"steps": 356, "rejected": 2, "rhs_evals": 2207, "jacobians": 7, "method_switches": 1},
        "rows_sha256": "ab12d26fb1ac1df2b404104ff6b8bbc4a5c2cc6d2b1596a5bc994ddc67b24526",
        "carried_sha256": "3bf3a2dafb768c9847e516cb0f0b41a780cf47dedc726b60f7d20fd8687354d1",
    },
    "bdf-k2000": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.3333333333333p-2",
        "rows": 31,
        "stats": {"steps": 730, "rejected": 156, "rhs_evals": 1637, "jacobians": 76, "method_switches": 0},
        "rows_sha256": "d0145b2000fcba11f10f98f6bbae10425e1b73e417501db69d2f4079f525b2ae",
        "carried_sha256": "b6d520241de605d3f7c8dcb2f3403dc40320c94d541cd1f5f044c7280cddf0ed",
    },
    "bdf-k2000-underflow": {
        "status": "diverged",
        "end_cause": "step_underflow",
        "t_end": "0x0.0p+0",
        "rows": 1,
        "stats": {"steps": 0, "rejected": 1, "rhs_evals": 3, "jacobians": 1, "method_switches": 0},
        "rows_sha256": "e493710efd6ecafa2d2ee26d941a95a7bf3f5bd58d3915f3d735b8d43c7197bd",
        "carried_sha256": "7ac39ba4007890b285f5fec6de6b6cff95b9cc082be6dfa0a78776d628418701",
    },
    "bdf-sinusoid-chunked": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.4000000000000p+2",
        "rows": 501,
        "stats": {"steps": 376, "rejected": 30, "rhs_evals": 1060, "jacobians": 22, "method_switches": 0},
        "rows_sha256": "5cd24951857c55daf01df4df509d4dfd98944fa99ed240db6bc50c1ac9de48fc",
        "carried_sha256": "ca96d3abe58dc00384de3d507e9024d4e3b8ceecf977e39cd1392c471039cde6",
    },
    "dopri-sinusoid": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.4000000000000p+2",
        "rows": 501,
        "stats": {"steps": 276, "rejected": 1, "rhs_evals": 2162, "jacobians": 0, "method_switches": 0},
        "rows_sha256": "6930251b9ab0577ed1d395c73ea6bd7f773e1f14e2d00499c17f4b08568ee9fd",
        "carried_sha256": "b9db6b779a9b5124a79721118696e234978ac983490505c4a42dea71a48b285c",
    },
    "rk4-k2000-nonfinite": {
        "status": "diverged",
        "end_cause": "non_finite",
        "t_end": "0x1.be46214c80e64p-15",
        "rows": 1,
        "stats": {"steps": 532, "rejected": 0, "rhs_evals": 2132, "jacobians": 0, "method_switches": 0},
        "rows_sha256": "e493710efd6ecafa2d2ee26d941a95a7bf3f5bd58d3915f3d735b8d43c7197bd",
        "carried_sha256": "63b4a5640e34670d11fc63ad44c041ac272232770b781ccf6540d96125abaeae",
    },
    "rk4-sinusoid": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.0000000000000p+1",
        "rows": 201,
        "stats": {"steps": 2000, "rejected": 0, "rhs_evals": 8200, "jacobians": 0, "method_switches": 0},
        "rows_sha256": "2742601af552d5b0ce281e1846f758382b36daa75360420ff083bef74151c31a",
        "carried_sha256": "acab0c5c53d5764628c884f7f277e4ab3ccba5fbc3c4e3802f621a286188dd59",
    },
    "rosenbrock-k2000": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.3333333333333p-2",
        "rows": 31,
        "stats": {"steps": 833, "rejected": 202, "rhs_evals": 2229, "jacobians": 129, "method_switches": 0},
        "rows_sha256": "191a5313957697322eb9a9b1ab7b22487950c845e2dea499fbe530a2cc8ad73a",
        "carried_sha256": "786509901556caaba35ded05b5dc545567d37c81fc2f7aab8022946f736840ea",
    },
    "rosenbrock-sinusoid": {
        "status": "finished",
        "end_cause": "completed",
        "t_end": "0x1.4000000000000p+2",
        "rows": 501,
        "stats": {"steps": 790, "rejected": 345, "rhs_evals": 3137, "jacobians": 367, "method_switches": 0},
        "rows_sha256": "1bbf96e566558ea49e0564c49ea2be45b3e2f6248dd34f9d3d95445724a6d035",
        "carried_sha256": "1a6fc2cc2d4f989515f772e2fe7e758e7e300e94cb4e72a71ba8006f8db57053",
    },
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_integrator_output_is_pinned(name):
    assert name in PINS, f"no pin for {name}: regenerate PINS"
    got = _run_with_budget(CASES[name])
    # the facts first (a readable difference), then the digests
    want = PINS[name]
    for key in ("status", "end_cause", "t_end", "rows", "stats"):
        assert got[key] == want[key], key
    assert got["rows_sha256"] == want["rows_sha256"]
    assert got["carried_sha256"] == want["carried_sha256"]


def test_the_pins_reach_every_method_and_ending():
    """The cases are what the module docstring says they are (so a pin cannot silently
    stop covering one)."""
    methods = {with_overrides(load_preset(c.preset), c.overrides).integrator.method for c in CASES.values()}
    assert methods == {"rk4", "dopri", "rosenbrock", "bdf", "auto"}
    causes = {p["end_cause"] for p in PINS.values()}
    assert causes == {"completed", "sway_mismatch", "step_underflow", "non_finite", "step_budget"}
    assert any(p["stats"]["method_switches"] > 2 for p in PINS.values())


if __name__ == "__main__":
    import pprint

    table = {name: _run_with_budget(CASES[name]) for name in sorted(CASES)}
    print("PINS: dict[str, dict[str, Any]] = " + pprint.pformat(table, width=100, sort_dicts=False))
