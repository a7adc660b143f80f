"""Kinematics of the planar AUV: J(psi) of eq. (1), its time derivative, and C(nu) of eq. (2).

    eta_dot = J(psi) nu,   J(psi) = [[cos psi, -sin psi, 0],
                                     [sin psi,  cos psi, 0],
                                     [0,        0,       1]]               (1)
    dJ/dt   = r S J(psi),  S = [[0, -1, 0], [1, 0, 0], [0, 0, 0]]          (psi_dot = r)
    C(nu)   = [[0, 0, -m22 v], [0, 0, m11 u], [m22 v, -m11 u, 0]]          (2)

This is the one place where the entries of J(psi) are written. Matrices are returned as
tuples of rows (no heap allocation, so the compiled right-hand side calls these in its hot
loop); ``np.array(rotation(psi))`` gives the array. The products J nu, J^T w and C(nu) nu
are what the simulation uses.
"""

from __future__ import annotations

import math

from sim_core._jit import jit
from sim_core._types import Mat3, Vec3, Vec3Like


@jit
def rotation(psi: float) -> Mat3:
    """J(psi) of eq. (1) (rad -> 3x3, rows as tuples): body-frame velocities to earth rates."""
    c, s = math.cos(psi), math.sin(psi)
    return (c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)


@jit
def earth_from_body(psi: float, u: float, v: float, r: float) -> Vec3:
    """J(psi) [u, v, r], eq. (1): the earth-frame rates (x_dot, y_dot, psi_dot).

    Only the planar block of J enters the sums: its third row and column are those of the
    identity (the yaw angle is the same in both frames), so adding their zeros is skipped.
    """
    j = rotation(psi)
    return j[0][0] * u + j[0][1] * v, j[1][0] * u + j[1][1] * v, r


@jit
def body_from_earth(psi: float, w0: float, w1: float, w2: float) -> Vec3:
    """J^T(psi) [w0, w1, w2]: an earth-frame vector in the body frame (J is orthogonal)."""
    j = rotation(psi)
    return j[0][0] * w0 + j[1][0] * w1, j[0][1] * w0 + j[1][1] * w1, w2


@jit
def rotation_rate(psi: float, r: float) -> Mat3:
    """dJ/dt = r S J(psi) (1/s, rows as tuples), for psi_dot = r (rad/s).

    S J(psi) moves the second row of J, negated, to the first and the first to the second;
    the third row of dJ/dt is zero (the third row of J is constant).
    """
    j = rotation(psi)
    return ((-r * j[1][0], -r * j[1][1], 0.0), (r * j[0][0], r * j[0][1], 0.0), (0.0, 0.0, 0.0))


@jit
def coriolis(nu: Vec3Like, m11: float, m22: float) -> Mat3:
    """C(nu) of eq. (2) (rows as tuples): skew-symmetric, so nu^T C(nu) nu = 0."""
    u, v = nu[0], nu[1]
    return (0.0, 0.0, -m22 * v), (0.0, 0.0, m11 * u), (m22 * v, -m11 * u, 0.0)


@jit
def coriolis_force(nu: Vec3Like, m11: float, m22: float) -> Vec3:
    """C(nu) nu of eq. (2), N and N m: [-m22 v r, m11 u r, (m22 - m11) u v].

    The third entry m22 v u - m11 u v is factored (one rounding fewer than the matrix
    product); every entry is otherwise the product C(nu) nu.
    """
    u, v, r = nu[0], nu[1], nu[2]
    return -m22 * v * r, m11 * u * r, (m22 - m11) * u * v
