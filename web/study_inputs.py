"""What the Studies tab's inputs offer and say (no viser imports): the axes a study may vary
and the gains a tune may search, with their default ranges, and the Study or TuneSpec the
entries describe (the models' ValidationError names a field they refuse).

The tab reads its inputs' values and hands them here; tested through the tab
(tests/web/test_studies_tab.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from studies.spec import Study
from studies.tune import TuneSpec

#: the axes a study of the tab may vary: (dotted Scenario path, its default lo, hi)
AXES: dict[str, tuple[float, float]] = {
    "disturbance.speed": (0.0, 0.4),
    "disturbance.direction": (0.0, 3.14),
    "vehicle.mass_scale.0": (0.7, 1.3),
    "vehicle.mass_scale.1": (0.7, 1.3),
    "vehicle.mass_scale.2": (0.7, 1.3),
    "controller.gains.K2": (20.0, 200.0),
    "controller.gains.gamma": (10.0, 100.0),
    "controller.gains.K1.0": (0.05, 0.5),
    "controller.gains.K1.1": (0.05, 0.5),
    "controller.gains.K1.2": (0.05, 0.5),
    "duration": (5.0, 60.0),
}
NO_AXIS = "(none)"
GRID, UNIFORM = "grid", "Monte Carlo (uniform)"
#: the gains a tune of the tab may search, with a default range
TUNE_GAINS: dict[str, tuple[float, float]] = {
    "controller.gains.K2": (20.0, 2000.0),
    "controller.gains.gamma": (5.0, 200.0),
    "controller.gains.K1.0": (0.02, 1.0),
    "controller.gains.K1.2": (0.02, 1.0),
}
OBJECTIVES = ("iae_norm", "input_energy", "int_tau_u_sq", "int_tau_r_sq")

#: one axis as its inputs stand: (dotted path or NO_AXIS, GRID or UNIFORM, (lo, hi), points)
AxisEntry = tuple[str, str, tuple[float, float], float]


def size_text(axes: Sequence[AxisEntry], draws: float) -> str:
    """ "Run starts 2 x 2 = 4 samples": the grid's points per axis times the draws."""
    factors = [max(1, int(points)) for path, kind, _, points in axes if path != NO_AXIS and kind == GRID]
    n_draws = max(1, int(draws))
    if n_draws > 1 or not factors:
        factors.append(n_draws)
    return f"Run starts {' x '.join(map(str, factors))} = {math.prod(factors)} samples."


def study_spec(preset: str, duration: float, axes: Sequence[AxisEntry], draws: float, seed: float) -> Study:
    """The Study the inputs describe (ValidationError naming the field)."""
    varied: dict[str, Any] = {}
    for path, kind, rng, points in axes:
        if path == NO_AXIS:
            continue
        lo, hi = (float(v) for v in rng)
        if kind == GRID:
            n = max(1, int(points))
            values = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
            varied[path] = {"grid": [round(float(v), 12) for v in values]}
        else:
            varied[path] = {"uniform": [lo, hi]}
    body = {
        "base": {"preset": preset, "set": {"duration": float(duration)}},
        "axes": varied,
        "samples": max(1, int(draws)),
        "seed": max(0, int(seed)),
        "name": "dashboard study",
    }
    return Study.model_validate(body)


def tune_spec(
    preset: str,
    duration: float,
    gain: str,
    rng: tuple[float, float],
    log: bool,
    objective: str,
    trials: float,
    seed: float,
) -> TuneSpec:
    """The TuneSpec the inputs describe: ``gain`` searched over ``rng`` (log-uniform if
    ``log``) for ``objective`` in ``trials`` trials (ValidationError naming the field)."""
    lo, hi = (float(v) for v in rng)
    body = {
        "scenarios": [{"preset": preset, "set": {"duration": float(duration)}}],
        "params": {gain: {"low": lo, "high": hi, "log": bool(log)}},
        "objective": objective,
        "trials": max(1, int(trials)),
        "seed": max(0, int(seed)),
    }
    return TuneSpec.model_validate(body)
