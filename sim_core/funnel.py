"""Prescribed-performance funnel (7)-(8) and the error map (14)-(15).

The error e_j must stay inside ``-elow_j(t) < e_j < ebar_j(t)`` (6), with

    ebar_j(t) = (ebar_j0 - ebar_jinf) exp(-mu_j t) + ebar_jinf        (7)
    elow_j(t) = (elow_j0 - elow_jinf) exp(-mu_j t) + elow_jinf        (8)

(``elow_j`` is the positive magnitude of the lower bound.)
"""

from __future__ import annotations

import math

from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3
from sim_core.layout import (
    FUNNEL_EBAR0,
    FUNNEL_EBAR_INF,
    FUNNEL_ELOW0,
    FUNNEL_ELOW_INF,
    FUNNEL_MU,
    FUNNEL_STRIDE,
    P_FUNNEL,
)


@jit
def bounds(t: float, p: FloatArray, j: int) -> tuple[float, float, float, float]:
    """(ebar, elow, d ebar/dt, d elow/dt) of axis j at time t, eqs. (7)-(8)."""
    q = P_FUNNEL + FUNNEL_STRIDE * j
    ebar0, ebar_inf = p[q + FUNNEL_EBAR0], p[q + FUNNEL_EBAR_INF]
    elow0, elow_inf = p[q + FUNNEL_ELOW0], p[q + FUNNEL_ELOW_INF]
    mu = p[q + FUNNEL_MU]
    decay = math.exp(-mu * t)
    return (
        (ebar0 - ebar_inf) * decay + ebar_inf,
        (elow0 - elow_inf) * decay + elow_inf,
        -mu * (ebar0 - ebar_inf) * decay,
        -mu * (elow0 - elow_inf) * decay,
    )


@jit
def error_map(e: float, ebar: float, elow: float) -> float:
    """Transformed error z1_j = e / ((ebar - e)(e + elow)), eq. (14)."""
    return e / ((ebar - e) * (e + elow))


@jit
def error_map_jacobian(
    e: float, ebar: float, elow: float, ebar_dot: float, elow_dot: float
) -> tuple[float, float]:
    """(P_j, Q_j) of eq. (15): dz1_j/dt = P_j de_j/dt + Q_j.

    The printed Q is garbled; this is the derivative of (14) (NOTES item 5), with
    D = (ebar - e)(e + elow):
        P = (e^2 + ebar elow) / D^2
        Q = (-e^2 (ebar_dot - elow_dot) - e (ebar_dot elow + ebar elow_dot)) / D^2
    """
    den = (ebar - e) * (e + elow)
    d2 = den * den
    P = (e * e + ebar * elow) / d2
    Q = (-e * e * (ebar_dot - elow_dot) - e * (ebar_dot * elow + ebar * elow_dot)) / d2
    return P, Q


@jit
def all_bounds(t: float, p: FloatArray) -> tuple[Vec3, Vec3]:
    """(ebar, elow) of the three axes at time t, as 3-tuples."""
    b0, l0, _, _ = bounds(t, p, 0)
    b1, l1, _, _ = bounds(t, p, 1)
    b2, l2, _, _ = bounds(t, p, 2)
    return (b0, b1, b2), (l0, l1, l2)
