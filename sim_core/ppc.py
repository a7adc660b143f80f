"""The paper's robust adaptive prescribed-performance law, eqs. (4)-(5) and (14)-(34).

Everything a reader holding the paper needs is here, in the paper's order. Readings of the
garbled or unstated parts are named options (NOTES.md), held in the parameter vector:

* ``approach`` (5): ``toward`` (default) points from the vehicle to the reference,
  theta = atan2(-e_y, -e_x); ``literal`` is the printed atan2(e_y, e_x).
* ``blend`` (5): ``wrap`` (default) psi_alpha = psi_d + s wrap(theta - psi_d);
  ``literal`` psi_alpha = theta s + psi_d (1 - s); s = tanh((e_x^2 + e_y^2)/delta).
* ``wrap_error``: e_psi = wrap(psi - psi_alpha) to (-pi, pi] (default) or the raw difference.
* ``norm`` (24): the 2-norm (spectral for phi_1, largest |entry| for the diagonal phi_2,
  phi_3; default) or the Frobenius norm.

Frames: eta = [x, y, psi] earth frame; nu = [u, v, r] body frame; tau = [tau_u, 0, tau_r];
J(psi) of (1) and its transpose are in :mod:`sim_core.kinematics`.
"""

from __future__ import annotations

import math

from sim_core import funnel
from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3, Vec3Like
from sim_core.kinematics import body_from_earth, earth_from_body
from sim_core.layout import (
    APPROACH_LITERAL,
    BLEND_LITERAL,
    CHI2,
    LAMBDA2,
    MHAT0,
    NORM_FRO,
    P_APPROACH,
    P_BLEND,
    P_DELTA,
    P_GAMMA,
    P_GAMMA_CHI,
    P_GAMMA_THETA,
    P_H,
    P_K1,
    P_K2,
    P_K3_11,
    P_K3_12,
    P_K3_22,
    P_K3_23,
    P_K3_33,
    P_NORM,
    P_OMEGA,
    P_SIGMA,
    P_TD,
    P_WRAP_ERR,
    PSI,
    THETA_HAT,
    XD0,
    R,
    U,
    V,
    X,
    Y,
)

#: what a control law returns: (tau_u, tau_r, e, psi_alpha, ebar, elow, N_2), see :func:`control`
ControlOutput = tuple[float, float, Vec3, float, Vec3, Vec3, float]


@jit
def wrap_angle(a: float) -> float:
    """Angle wrapped to (-pi, pi] (NOTES item 4); angles already there are returned as is."""
    if -math.pi < a <= math.pi:
        return a
    w = a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))
    # rounding can leave w one ulp outside the interval
    if w > math.pi:
        w -= 2.0 * math.pi
    elif w <= -math.pi:
        w += 2.0 * math.pi
    return w


# --- eq. (5): approach angle ---------------------------------------------------------------


@jit
def approach_angle(
    ex: float, ey: float, dex: float, dey: float, psi_d: float, psi_d_dot: float, p: FloatArray
) -> tuple[float, float]:
    """Approach angle psi_alpha of eq. (5) and its time derivative (NOTES items 2 and 6).

    ``dex, dey`` are de_x/dt, de_y/dt = (J(psi) nu - eta_d_dot)_{x,y}.
    """
    delta = p[P_DELTA]
    rho2 = ex * ex + ey * ey
    q = rho2 / delta
    s = math.tanh(q)
    ds = (1.0 - s * s) * 2.0 * (ex * dex + ey * dey) / delta
    # s * d(theta)/dt without the 0/0 at e = 0: s / rho2 = (tanh(q)/q) / delta
    s_over_rho2 = (1.0 - q * q / 3.0) / delta if q < 1e-4 else s / rho2
    s_theta_dot = s_over_rho2 * (ex * dey - ey * dex)
    if int(p[P_APPROACH]) == APPROACH_LITERAL:
        theta = math.atan2(ey, ex)
    else:
        theta = math.atan2(-ey, -ex)
    if int(p[P_BLEND]) == BLEND_LITERAL:
        psi_alpha = theta * s + psi_d * (1.0 - s)
        psi_alpha_dot = s_theta_dot + theta * ds + psi_d_dot * (1.0 - s) - psi_d * ds
    else:
        gap = wrap_angle(theta - psi_d)
        psi_alpha = psi_d + s * gap
        psi_alpha_dot = psi_d_dot + ds * gap + s_theta_dot - s * psi_d_dot
    return psi_alpha, psi_alpha_dot


# --- eq. (4): tracking error -------------------------------------------------------------


@jit
def tracking_error(
    y: FloatArray,
    xd: float,
    yd: float,
    dxd: float,
    dyd: float,
    psi_d: float,
    psi_d_dot: float,
    p: FloatArray,
) -> tuple[Vec3, Vec3, float]:
    """e = eta - eta_alpha (4) and eta_alpha_dot, plus psi_alpha.

    Returns the 3-tuples e and eta_alpha_dot, and psi_alpha.
    """
    psi = y[PSI]
    xdot, ydot, _ = earth_from_body(psi, y[U], y[V], y[R])  # (1)
    ex, ey = y[X] - xd, y[Y] - yd
    dex, dey = xdot - dxd, ydot - dyd
    psi_alpha, psi_alpha_dot = approach_angle(ex, ey, dex, dey, psi_d, psi_d_dot, p)
    epsi = psi - psi_alpha
    if p[P_WRAP_ERR] != 0.0:
        epsi = wrap_angle(epsi)
    return (ex, ey, epsi), (dxd, dyd, psi_alpha_dot), psi_alpha


# --- eqs. (14)-(15): error map -------------------------------------------------------------


@jit
def _axis(t: float, e: float, p: FloatArray, j: int) -> tuple[float, float, float, float, float]:
    eb, el, deb, delo = funnel.bounds(t, p, j)
    P, Q = funnel.error_map_jacobian(e, eb, el, deb, delo)
    return funnel.error_map(e, eb, el), P, Q, eb, el


@jit
def transformed_error(t: float, e: Vec3Like, p: FloatArray) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3]:
    """z1 (14), P and Q (15) per axis, and the funnel bounds (7)-(8), as 3-tuples."""
    z0, P0, Q0, eb0, el0 = _axis(t, e[0], p, 0)
    z1_, P1, Q1, eb1, el1 = _axis(t, e[1], p, 1)
    z2, P2, Q2, eb2, el2 = _axis(t, e[2], p, 2)
    return (z0, z1_, z2), (P0, P1, P2), (Q0, Q1, Q2), (eb0, eb1, eb2), (el0, el1, el2)


# --- eq. (17)-(18): intermediate control and DSC filter ---------------------------------


@jit
def intermediate_control(
    psi: float, z1: Vec3Like, P: Vec3Like, Q: Vec3Like, eta_alpha_dot: Vec3Like, p: FloatArray
) -> Vec3:
    """alpha = J^T(psi) [P^-1 (-K1 z1 - Q) + eta_alpha_dot - P z1], eq. (17); K1 diagonal."""
    w0 = (-p[P_K1] * z1[0] - Q[0]) / P[0] + eta_alpha_dot[0] - P[0] * z1[0]
    w1 = (-p[P_K1 + 1] * z1[1] - Q[1]) / P[1] + eta_alpha_dot[1] - P[1] * z1[1]
    w2 = (-p[P_K1 + 2] * z1[2] - Q[2]) / P[2] + eta_alpha_dot[2] - P[2] * z1[2]
    return body_from_earth(psi, w0, w1, w2)


@jit
def filter_rate(alpha: Vec3Like, y: FloatArray, p: FloatArray) -> Vec3:
    """X_d_dot from T_d X_d_dot + X_d = alpha, eq. (18)."""
    td = p[P_TD]
    return ((alpha[0] - y[XD0]) / td, (alpha[1] - y[XD0 + 1]) / td, (alpha[2] - y[XD0 + 2]) / td)


# --- eq. (24): the bounding function phi(||rho||) ------------------------------------------


@jit
def _sym3_max_eig(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float) -> float:
    """Largest eigenvalue of a symmetric 3x3 matrix (closed form, trigonometric)."""
    # scale to unit size so the degeneracy test below is relative
    scale = max(abs(a00), abs(a01), abs(a02), abs(a11), abs(a12), abs(a22))
    if scale == 0.0:
        return 0.0
    a00, a01, a02, a11, a12, a22 = (
        a00 / scale,
        a01 / scale,
        a02 / scale,
        a11 / scale,
        a12 / scale,
        a22 / scale,
    )
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    if p2 <= 1e-30:
        return q * scale
    pp = math.sqrt(p2 / 6.0)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    rr = det / (2.0 * pp * pp * pp)
    rr = min(1.0, max(-1.0, rr))
    return (q + 2.0 * pp * math.cos(math.acos(rr) / 3.0)) * scale


@jit
def phi1_norm(u: float, v: float, r: float, xd1: float, xd2: float, xd3: float, use_fro: bool) -> float:
    """||phi_1(nu, X_d_dot)|| of eq. (22): spectral (default) or Frobenius."""
    # phi_1 = [[X_d1', -v r, 0], [u r, X_d2', 0], [-u v, u v, X_d3']]
    m00, m01 = xd1, -v * r
    m10, m11 = u * r, xd2
    m20, m21, m22 = -u * v, u * v, xd3
    if use_fro:
        return math.sqrt(m00 * m00 + m01 * m01 + m10 * m10 + m11 * m11 + m20 * m20 + m21 * m21 + m22 * m22)
    # A^T A
    a00 = m00 * m00 + m10 * m10 + m20 * m20
    a01 = m00 * m01 + m10 * m11 + m20 * m21
    a02 = m20 * m22
    a11 = m01 * m01 + m11 * m11 + m21 * m21
    a12 = m21 * m22
    a22 = m22 * m22
    return math.sqrt(max(0.0, _sym3_max_eig(a00, a01, a02, a11, a12, a22)))


@jit
def bounding_function(nu: Vec3Like, xd_dot: Vec3Like, p: FloatArray) -> float:
    """phi(||rho||) = ||phi_1|| + ||phi_2|| + ||phi_3|| + 1, eq. (24)."""
    u, v, r = nu[0], nu[1], nu[2]
    use_fro = int(p[P_NORM]) == NORM_FRO
    n1 = phi1_norm(u, v, r, xd_dot[0], xd_dot[1], xd_dot[2], use_fro)
    if use_fro:
        n2 = math.sqrt(u * u + v * v + r * r)
        n3 = math.sqrt(u**4 + v**4 + r**4)
    else:
        n2 = max(abs(u), max(abs(v), abs(r)))
        n3 = max(u * u, max(v * v, r * r))
    return n1 + n2 + n3 + 1.0


# --- eqs. (25)-(34): additional control, control law, adaptive laws ---------------------


@jit
def nussbaum(chi: float) -> float:
    """N_2(chi_2) = chi_2^2 cos(chi_2), eq. (29)."""
    return chi * chi * math.cos(chi)


@jit
def k3_times(zb: Vec3Like, p: FloatArray) -> Vec3:
    """K3 zbar2 with K3 = [[k11, k12, 0], [-k12, k22, -k23], [0, k23, k33]] (Section 3)."""
    k11, k12, k22, k23, k33 = p[P_K3_11], p[P_K3_12], p[P_K3_22], p[P_K3_23], p[P_K3_33]
    return (
        k11 * zb[0] + k12 * zb[1],
        -k12 * zb[0] + k22 * zb[1] - k23 * zb[2],
        k23 * zb[1] + k33 * zb[2],
    )


@jit
def step2(
    y: FloatArray, xd_dot: Vec3Like, feedback: Vec3Like, p: FloatArray, dy: FloatArray
) -> tuple[float, float, float]:
    """Step 2 of the design, shared by the PPC law and the comparison law.

    ``feedback`` is J^T(psi) P z1 for the PPC law (32) and J^T(psi) e for the comparison law
    (51) (NOTES item 9). Writes the controller-state derivatives (26), (30), (33), (34) into
    ``dy`` and returns (tau_u, tau_r, N_2) of the unsaturated law tau = M_hat tau_bar (32).
    """
    nu = (y[U], y[V], y[R])
    K2 = p[P_K2]
    lam2 = y[LAMBDA2]
    chi2 = y[CHI2]
    theta_hat = y[THETA_HAT]
    th = math.tanh(lam2)
    # (25): zbar2 = nu - X_d + K2 T(lambda), T = [0, tanh(lambda2), 0]
    zb = (y[U] - y[XD0], y[V] - y[XD0 + 1] + K2 * th, y[R] - y[XD0 + 2])
    phi = bounding_function(nu, xd_dot, p)
    phi2 = phi * phi
    k3zb = k3_times(zb, p)
    # common bracket of (28) and (32): -K3 zbar2 - J^T P z1 - Theta_hat phi^2 zbar2
    g = (
        -k3zb[0] - feedback[0] - theta_hat * phi2 * zb[0],
        -k3zb[1] - feedback[1] - theta_hat * phi2 * zb[1],
        -k3zb[2] - feedback[2] - theta_hat * phi2 * zb[2],
    )
    # (28) with L1 = diag(0, 1, 0) and Lambda_2 = d tanh / d lambda2
    big_lambda2 = 1.0 - th * th
    xi_bar2 = g[1] + p[P_GAMMA] * big_lambda2 * lam2
    # (27), (29): xi = N xi_bar
    n2 = nussbaum(chi2)
    xi2 = n2 * xi_bar2
    # (26): lambda_dot = K2^-1 (-gamma lambda + xi)
    dy[LAMBDA2] = (-p[P_GAMMA] * lam2 + xi2) / K2
    # (30)
    dy[CHI2] = p[P_GAMMA_CHI] * zb[1] * xi_bar2
    # (32): tau_bar = L2 g, L2 = diag(1, 0, 1); tau = M_hat tau_bar
    tau_bar0, tau_bar2 = g[0], g[2]
    m_hat = (y[MHAT0], y[MHAT0 + 1], y[MHAT0 + 2])
    # (33): m_hat_jj' = -H_j (tau_bar_j zbar2_j + Omega_j m_hat_jj)
    dy[MHAT0] = -p[P_H] * (tau_bar0 * zb[0] + p[P_OMEGA] * m_hat[0])
    dy[MHAT0 + 1] = -p[P_H + 1] * (p[P_OMEGA + 1] * m_hat[1])
    dy[MHAT0 + 2] = -p[P_H + 2] * (tau_bar2 * zb[2] + p[P_OMEGA + 2] * m_hat[2])
    # (34): Theta_hat' = Gamma [phi^2 ||zbar2||^2 - sigma Theta_hat]
    dy[THETA_HAT] = p[P_GAMMA_THETA] * (
        phi2 * (zb[0] ** 2 + zb[1] ** 2 + zb[2] ** 2) - p[P_SIGMA] * theta_hat
    )
    return m_hat[0] * tau_bar0, m_hat[2] * tau_bar2, n2


@jit
def control(
    t: float,
    y: FloatArray,
    xd: float,
    yd: float,
    dxd: float,
    dyd: float,
    psi_d: float,
    psi_d_dot: float,
    p: FloatArray,
    dy: FloatArray,
) -> ControlOutput:
    """The PPC law: controller derivatives into ``dy``; returns (tau_u, tau_r, e, psi_alpha,
    ebar, elow, N_2)."""
    e, eta_alpha_dot, psi_alpha = tracking_error(y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p)
    z1, P, Q, ebar, elow = transformed_error(t, e, p)
    alpha = intermediate_control(y[PSI], z1, P, Q, eta_alpha_dot, p)
    xd_dot = filter_rate(alpha, y, p)
    dy[XD0], dy[XD0 + 1], dy[XD0 + 2] = xd_dot
    feedback = body_from_earth(y[PSI], P[0] * z1[0], P[1] * z1[1], P[2] * z1[2])
    tau_u, tau_r, n2 = step2(y, xd_dot, feedback, p, dy)
    return tau_u, tau_r, e, psi_alpha, ebar, elow, n2
