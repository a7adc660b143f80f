"""The AUV in the horizontal plane, eqs. (1)-(2), with the Cui et al. parameters (Section 4).

    eta_dot = J(psi) nu                                   (1)
    M nu_dot + C(nu) nu + D(nu) nu = tau + d(t)           (2)

J(psi) and C(nu) are in :mod:`sim_core.kinematics`; this module has the damping D(nu) and
nu_dot. State and parameter slots are named in :mod:`sim_core.layout`.
"""

from __future__ import annotations

from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3, Vec3Like
from sim_core.kinematics import coriolis_force
from sim_core.layout import P_M11, P_M22, P_M33, P_NR, P_NRR, P_XU, P_XUU, P_YV, P_YVV, R, U, V


@jit
def damping_diag(nu: Vec3Like, p: FloatArray) -> Vec3:
    """Diagonal of D(nu): d_jj = linear + quadratic |.| terms, kg/s (kg m^2/s for yaw)."""
    return (
        p[P_XU] + p[P_XUU] * abs(nu[0]),
        p[P_YV] + p[P_YVV] * abs(nu[1]),
        p[P_NR] + p[P_NRR] * abs(nu[2]),
    )


@jit
def body_acceleration(
    nu: Vec3Like, tau_u: float, tau_r: float, d: Vec3Like, p: FloatArray, out: FloatArray
) -> None:
    """nu_dot from eq. (2): M^-1 (tau + d - C(nu) nu - D(nu) nu), into ``out[U:R + 1]``."""
    u, v, r = nu[0], nu[1], nu[2]
    m11, m22, m33 = p[P_M11], p[P_M22], p[P_M33]
    dd = damping_diag(nu, p)
    cn = coriolis_force(nu, m11, m22)
    # tau = [tau_u, 0, tau_r]: the vehicle has no sway actuator
    out[U] = (tau_u + d[0] - cn[0] - dd[0] * u) / m11
    out[V] = (d[1] - cn[1] - dd[1] * v) / m22
    out[R] = (tau_r + d[2] - cn[2] - dd[2] * r) / m33
