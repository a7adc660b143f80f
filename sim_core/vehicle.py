"""The AUV in the horizontal plane, eqs. (1)-(2), with the Cui et al. parameters (Section 4).

    eta_dot = J(psi) nu                                   (1)
    M nu_dot + C(nu) nu + D(nu) nu = tau + d(t)           (2)

State and parameter slots are named in :mod:`sim_core.layout`.
"""

from __future__ import annotations

import math

import numpy as np

from sim_core._jit import jit
from sim_core.layout import P_M11, P_M22, P_M33, P_NR, P_NRR, P_XU, P_XUU, P_YV, P_YVV, R, U, V


@jit
def rotation(psi):
    """J(psi) of eq. (1): body-frame velocities to earth-frame rates."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@jit
def coriolis(nu, m11, m22):
    """C(nu) of eq. (2) (skew-symmetric)."""
    u, v = nu[0], nu[1]
    return np.array([[0.0, 0.0, -m22 * v], [0.0, 0.0, m11 * u], [m22 * v, -m11 * u, 0.0]])


@jit
def damping_diag(nu, p):
    """Diagonal of D(nu): d_jj = linear + quadratic |.| terms, kg/s (kg m^2/s for yaw)."""
    return (
        p[P_XU] + p[P_XUU] * abs(nu[0]),
        p[P_YV] + p[P_YVV] * abs(nu[1]),
        p[P_NR] + p[P_NRR] * abs(nu[2]),
    )


@jit
def body_acceleration(nu, tau_u, tau_r, d, p, out):
    """nu_dot from eq. (2): M^-1 (tau + d - C(nu) nu - D(nu) nu), into ``out[U:R + 1]``."""
    u, v, r = nu[0], nu[1], nu[2]
    m11, m22, m33 = p[P_M11], p[P_M22], p[P_M33]
    dd = damping_diag(nu, p)
    # C(nu) nu = [-m22 v r, m11 u r, (m22 - m11) u v]
    out[U] = (tau_u + d[0] + m22 * v * r - dd[0] * u) / m11
    out[V] = (d[1] - m11 * u * r - dd[1] * v) / m22
    out[R] = (tau_r + d[2] - (m22 - m11) * u * v - dd[2] * r) / m33
