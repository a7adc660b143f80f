"""The tracking error at t = 0, without compiling anything: is the start inside the funnel?

A run whose error starts on or outside its funnel bound ends at t = 0 (the compiled check of
:func:`sim_core.closed_loop.check`); the Scenario refuses it before it runs instead, with a
sentence naming the axis and both numbers (:func:`outside_funnel`). The error is computed by
the same functions the closed loop uses (:func:`~sim_core.reference.position_reference`,
:func:`~sim_core.reference.desired_heading`, :func:`~sim_core.ppc.tracking_error`), run as
plain Python (:func:`sim_core._jit.interpreted`), so validating a Scenario never waits for
numba; over the slots of the parameter vector that the Scenario writes itself
(:meth:`~sim_core.scenario.Scenario.start_parameters`), so it compiles nothing else and imports
neither the Scenario nor the compiler (:mod:`sim_core.compiled` imports the Scenario).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache
from typing import Any, Protocol

import numpy as np

from sim_core import layout as L
from sim_core._jit import interpreted
from sim_core._types import FloatArray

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


class Pose(Protocol):
    """The start of a run: ``eta`` (x, y in m, psi in rad) and ``nu`` (u, v in m/s, r in rad/s)."""

    @property
    def eta(self) -> tuple[float, float, float]: ...

    @property
    def nu(self) -> tuple[float, float, float]: ...


class Start(Protocol):
    """What the check reads of a run to be: a :class:`sim_core.scenario.Scenario` is one."""

    @property
    def initial(self) -> Pose: ...

    def start_parameters(self) -> tuple[FloatArray, list[FloatArray]]: ...


def errors_at_start(
    p: FloatArray, tab: FloatArray, eta: Sequence[float], nu: Sequence[float]
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(e, ebar, elow) at t = 0 of the start (eta, nu): the errors (4) and their bounds
    (7)-(8), per axis, from the parameter vector and table of the compiled model (of them,
    only the reference's, the heading's, the law options' and the funnel's slots are read)."""
    position_reference, desired_heading, tracking_error, all_bounds = _plain()
    y = np.zeros(L.N_STATE)
    y[L.ETA] = eta
    y[L.NU] = nu
    xd, yd, dxd, dyd, ddxd, ddyd = position_reference(0.0, p, tab)
    psi_d, psi_d_dot = desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)
    e, _, _ = tracking_error(y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p)
    ebar, elow = all_bounds(0.0, p)
    return tuple(e), tuple(ebar), tuple(elow)


def initial_errors(sc: Start) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """(e, ebar, elow) at t = 0 of a Scenario: :func:`errors_at_start` over its
    :meth:`~sim_core.scenario.Scenario.start_parameters`."""
    p, tables = sc.start_parameters()
    tab = np.concatenate(tables) if tables else np.zeros(1)
    return errors_at_start(p, tab, sc.initial.eta, sc.initial.nu)


def outside_funnel(sc: Start) -> str | None:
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
