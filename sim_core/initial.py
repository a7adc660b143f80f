"""The tracking error at t = 0, without compiling anything: is the start inside the funnel?

A run whose error starts on or outside its funnel bound ends at t = 0 (the compiled check of
:func:`sim_core.closed_loop.check`); the Scenario refuses it before it runs instead, with a
sentence naming the axis and both numbers (:func:`outside_funnel`). The error is computed by
the same functions the closed loop uses (:func:`~sim_core.reference.position_reference`,
:func:`~sim_core.reference.desired_heading`, :func:`~sim_core.ppc.tracking_error`), run as
plain Python (:func:`sim_core._jit.interpreted`), so validating a Scenario never waits for
numba.
"""

from __future__ import annotations

import math
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np

from sim_core import layout as L
from sim_core._jit import interpreted

if TYPE_CHECKING:
    from sim_core.scenario import Scenario

AXES = ("e_x", "e_y", "e_psi")
UNITS = ("m", "m", "rad")
FUNNEL_FIELDS = ("funnel.x", "funnel.y", "funnel.psi")


@cache
def _plain() -> tuple[Any, Any, Any, Any]:
    from sim_core import funnel, ppc, reference

    return (
        interpreted(reference.position_reference),
        interpreted(reference.desired_heading),
        interpreted(ppc.tracking_error),
        interpreted(funnel.all_bounds),
    )


def initial_errors(sc: Scenario) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(e, ebar, elow) at t = 0: the errors (4) and their bounds (7)-(8), per axis."""
    from sim_core.compiled import compile_scenario
    from sim_core.scenario import NoDisturbance

    # the disturbance does not enter e(0); a Gauss-Markov table would cost ~10 ms to draw
    p, tab = compile_scenario(sc.model_copy(update={"disturbance": NoDisturbance()}))
    position_reference, desired_heading, tracking_error, all_bounds = _plain()
    y = np.zeros(L.N_STATE)
    y[L.ETA] = sc.initial.eta
    y[L.NU] = sc.initial.nu
    xd, yd, dxd, dyd, ddxd, ddyd = position_reference(0.0, p, tab)
    psi_d, psi_d_dot = desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)
    e, _, _ = tracking_error(y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p)
    ebar, elow = all_bounds(0.0, p)
    return tuple(e), tuple(ebar), tuple(elow)


def outside_funnel(sc: Scenario) -> str | None:
    """The sentence refusing a start on or outside a funnel bound, or None when inside.

    Inside means -elow_j(0) < e_j(0) < ebar_j(0) for every axis, the compiled check's
    strict inequalities.
    """
    e, ebar, elow = initial_errors(sc)
    for j in range(3):
        if -elow[j] < e[j] < ebar[j] and math.isfinite(e[j]):
            continue
        unit = UNITS[j]
        deg = f" ({math.degrees(e[j]):.3g} deg)" if unit == "rad" else ""
        return (
            f"the initial error {AXES[j]} = {e[j]:.4g} {unit}{deg} is outside its funnel at "
            f"t = 0, which allows {-elow[j]:.4g} < {AXES[j]} < {ebar[j]:.4g} {unit}: start the "
            f"vehicle closer to the reference (initial.eta) or widen {FUNNEL_FIELDS[j]} "
            "(elow0, ebar0)"
        )
    return None
