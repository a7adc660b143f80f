"""Environmental disturbances d(t) in the body frame, the d(t) of eq. (2).

=================  ======================================================================
kind               model
=================  ======================================================================
none               d = 0
paper-49           d = J^T(psi) f(t), f of eq. (49) (Case 1), times ``scale``
paper-50           d = J^T(psi) f(t), f of eq. (50) (Case 2), times ``scale``
current            a uniform earth-frame current V_c (speed, direction): the damping acts on
                   the velocity relative to the water, nu_r = nu - J^T(psi) [V_c, 0], so
                   d = D(nu) nu - D(nu_r) nu_r
gauss-markov       the same with V_c(t) a seeded first-order Gauss-Markov process per axis,
                   sampled on a fixed grid in ``tab`` and interpolated linearly
=================  ======================================================================

Parameters ``p[P_DIST:P_DIST + N_DIST]`` (slots named in :mod:`sim_core.layout`): paper kinds
``P_DIST_SCALE``; current ``P_CURRENT_SPEED`` (m/s), ``P_CURRENT_DIRECTION`` (rad);
gauss-markov: none at run time (the table holds the samples).
"""

from __future__ import annotations

import math

import numpy as np

from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3, Vec3Like
from sim_core.kinematics import body_from_earth
from sim_core.layout import (
    DIST_CURRENT,
    DIST_GAUSS_MARKOV,
    DIST_PAPER49,
    DIST_PAPER50,
    P_CURRENT_DIRECTION,
    P_CURRENT_SPEED,
    P_DIST_KIND,
    P_DIST_SCALE,
    P_TAB_DIST,
)
from sim_core.vehicle import damping_diag


@jit
def earth_force_49(t: float) -> Vec3:
    """f(t) of eq. (49), N and N m (Case 1)."""
    return (
        10.0 + 1.8 * math.sin(0.7 * t) + 1.2 * math.sin(0.05 * t) + 1.2 * math.sin(0.9 * t),
        5.0 + 0.4 * math.sin(0.1 * t) + 0.2 * math.cos(0.6 * t),
        0.0,
    )


@jit
def earth_force_50(t: float) -> Vec3:
    """f(t) of eq. (50), N and N m (Case 2)."""
    return (
        14.0 + math.sin(0.8 * t + math.pi / 8) - 0.5 * math.sin(0.5 * math.pi * t),
        8.0 + 1.2 * math.sin(0.8 * t + math.pi / 8) + 0.6 * math.sin(0.6 * math.pi * t),
        3.0 + math.sin(0.8 * t + math.pi / 6) - 0.5 * math.sin(0.3 * math.pi * t),
    )


@jit
def _current_force(psi: float, nu: Vec3Like, vcx: float, vcy: float, p: FloatArray) -> Vec3:
    # current in the body frame: J^T(psi) [vcx, vcy, 0]
    ucb, vcb, _ = body_from_earth(psi, vcx, vcy, 0.0)
    nur = (nu[0] - ucb, nu[1] - vcb, nu[2])
    d_abs = damping_diag(nu, p)
    d_rel = damping_diag(nur, p)
    return (
        d_abs[0] * nu[0] - d_rel[0] * nur[0],
        d_abs[1] * nu[1] - d_rel[1] * nur[1],
        0.0,
    )


@jit
def gauss_markov_velocity(t: float, tab: FloatArray, off: int) -> tuple[float, float]:
    """Current (vcx, vcy) at t from the sample table ``[n, dt, vx0, vy0, vx1, vy1, ...]``."""
    n = int(tab[off])
    dt = tab[off + 1]
    s = t / dt
    k = int(math.floor(s))
    if k < 0:
        k, w = 0, 0.0
    elif k >= n - 1:
        k, w = n - 2, 1.0
    else:
        w = s - k
    b = off + 2 + 2 * k
    return (
        (1.0 - w) * tab[b] + w * tab[b + 2],
        (1.0 - w) * tab[b + 1] + w * tab[b + 3],
    )


@jit
def body_disturbance(t: float, psi: float, nu: Vec3Like, p: FloatArray, tab: FloatArray) -> Vec3:
    """d(t) in the body frame, (N, N, N m)."""
    kind = int(p[P_DIST_KIND])
    if kind == DIST_PAPER49 or kind == DIST_PAPER50:
        if kind == DIST_PAPER49:
            fx, fy, fn = earth_force_49(t)
        else:
            fx, fy, fn = earth_force_50(t)
        k = p[P_DIST_SCALE]
        bx, by, bn = body_from_earth(psi, fx, fy, fn)  # J^T(psi) f
        return k * bx, k * by, k * bn
    if kind == DIST_CURRENT:
        speed, direction = p[P_CURRENT_SPEED], p[P_CURRENT_DIRECTION]
        return _current_force(psi, nu, speed * math.cos(direction), speed * math.sin(direction), p)
    if kind == DIST_GAUSS_MARKOV:
        vcx, vcy = gauss_markov_velocity(t, tab, int(p[P_TAB_DIST]))
        return _current_force(psi, nu, vcx, vcy, p)
    return 0.0, 0.0, 0.0


def gauss_markov_table(
    duration_s: float,
    mean: tuple[float, float],
    sigma: float,
    time_constant_s: float,
    seed: int,
    sample_dt_s: float = 0.1,
) -> FloatArray:
    """Samples of a first-order Gauss-Markov current, exact discretisation, seeded.

    dv = -(v - mean)/T dt + sigma sqrt(2/T) dW per earth axis: stationary standard deviation
    ``sigma`` (m/s) around ``mean`` (m/s). Deterministic for a given seed.
    """
    n = int(math.ceil(duration_s / sample_dt_s)) + 2
    rng = np.random.default_rng(seed)
    a = math.exp(-sample_dt_s / time_constant_s)
    b = sigma * math.sqrt(1.0 - a * a)
    v = np.empty((n, 2))
    v[0] = mean
    noise = rng.standard_normal((n, 2))
    for k in range(1, n):
        v[k] = mean + a * (v[k - 1] - mean) + b * noise[k]
    return np.concatenate([[n, sample_dt_s], v.ravel()])
