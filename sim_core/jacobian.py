"""Analytic Jacobian d(dy/dt)/dy of the closed loop, for implicit (BDF, Rosenbrock) steps.

:func:`closed_loop_jacobian` is forward-mode differentiation written by hand: it walks the
right-hand side :func:`sim_core.closed_loop.closed_loop` in its own order (reference, law,
actuators, disturbance, vehicle) and pairs every intermediate scalar ``a`` with its gradient
row ``d a / d y`` (N_STATE entries, one per state of :mod:`sim_core.layout`). Values come from
the scalar functions the right-hand side calls; only the local partial derivatives are written
here, each next to the equation it differentiates.

The gradient rows live in one work array ``W`` (allocated once per call), addressed by the
named row constants ``_G_*`` below; rows 0 .. N_STATE - 1 are the Jacobian's own rows
(W[U] = d u_dot / d y, ...). The row arithmetic takes (W, row indices) rather than row views:
each view costs numba a reference-count round trip, which made an earlier version of this
module about 1.5 times slower.

Non-differentiable points take the derivative of the branch the function itself takes there:

* ``abs``: slope +1 at 0 (it enters as ``x |x|`` in the damping, which is C1 anyway, and
  through the max of |u|, |v|, |r| in (24));
* ``max``/``min`` (numba's, like Python's, keep the first argument unless a later one is
  strictly larger/smaller): the selected argument's gradient; so an actuator exactly at its
  limit, or beyond it, has zero derivative (the clipped side);
* ``wrap_angle``: slope 1 (the 2 pi jump has no derivative);
* the spectral norm at a repeated largest singular value: see :func:`_spectral_sensitivity`;
* both norms of phi_1 at phi_1 = 0 (t = 0 of every preset: X_d(0) = alpha(0) and v = r = 0):
  the subgradient 0, as for sqrt(max(0, lambda)) at lambda = 0.

The reference eta_d(t), the desired heading psi_d (computed from the reference alone, in both
readings), the funnel bounds (7)-(8), f(t) of (49)-(50) and the Gauss-Markov current depend on
t only: they have no state derivative.

Cost (``python -m auv_ppc.bench.jacobian``, states of paper-case-1-k2000 and of the comparison
law): 2.4-2.8 right-hand-side calls, where a forward-difference Jacobian costs N_STATE = 15.
"""

from __future__ import annotations

import math

import numpy as np

from sim_core import funnel
from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3Like
from sim_core.com import intermediate_control as com_intermediate_control
from sim_core.disturbance import body_disturbance, gauss_markov_velocity
from sim_core.kinematics import body_from_earth, earth_from_body, rotation
from sim_core.layout import (
    APPROACH_LITERAL,
    BLEND_LITERAL,
    CHI2,
    DIST_CURRENT,
    DIST_GAUSS_MARKOV,
    DIST_PAPER49,
    DIST_PAPER50,
    LAMBDA2,
    LAW_COM,
    MHAT0,
    N_STATE,
    NORM_FRO,
    P_APPROACH,
    P_BLEND,
    P_CURRENT_DIRECTION,
    P_CURRENT_SPEED,
    P_DELTA,
    P_DIST_KIND,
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
    P_LAW,
    P_M11,
    P_M22,
    P_M33,
    P_NORM,
    P_NR,
    P_NRR,
    P_OMEGA,
    P_SIGMA,
    P_TAB_DIST,
    P_TAU_R_MAX,
    P_TAU_U_MAX,
    P_TD,
    P_XU,
    P_XUU,
    P_YV,
    P_YVV,
    PSI,
    THETA_HAT,
    XD0,
    R,
    U,
    V,
    X,
    Y,
)
from sim_core.ppc import (
    _sym3_max_eig,
    bounding_function,
    filter_rate,
    intermediate_control,
    nussbaum,
    phi1_norm,
    tracking_error,
    wrap_angle,
)
from sim_core.reference import desired_heading, position_reference

#: d phi / d (u, v, r, X_d1', X_d2', X_d3'), see :func:`bounding_function_gradient`
PhiGradient = tuple[float, float, float, float, float, float]

# --- rows of the work array W (N_STATE entries each) -----------------------------------------
# 0 .. N_STATE - 1: the Jacobian's rows, indexed like the state (X, Y, ..., THETA_HAT)
_G_E = N_STATE  # e_x, e_y, e_psi of (4): _G_E + j
_G_PSI_ALPHA = _G_E + 3  # psi_alpha of (5)
_G_PSI_ALPHA_DOT = _G_E + 4  # d psi_alpha / dt
_G_W = _G_E + 5  # the earth-frame bracket of (17) (or (52)) that J^T(psi) turns into alpha: + j
_G_ALPHA = _G_W + 3  # alpha of (17) / alpha_com of (52): + j
_G_FB_EARTH = _G_ALPHA + 3  # P z1 (PPC) or e (comparison law), earth frame: + j
_G_FB = _G_FB_EARTH + 3  # the feedback J^T(psi) P z1 or J^T(psi) e: + j
_G_ZB = _G_FB + 3  # zbar2 of (25): + j
_G_PHI = _G_ZB + 3  # phi of (24)
_G_G = _G_PHI + 1  # the common bracket g of (28) and (32): + j
_G_XI_BAR = _G_G + 3  # xi_bar_2 of (28)
_G_TAU_U = _G_XI_BAR + 1  # tau_u, applied (after the actuator limit)
_G_TAU_R = _G_TAU_U + 1  # tau_r, applied
_G_D = _G_TAU_R + 1  # body-frame disturbance d_1, d_2 (d_3 never depends on the state): + j
# temporaries of the approach angle (5): s, c = e . de/dt, ds/dt, s / rho^2, w = e x de/dt,
# s dtheta/dt, theta
_G_S = _G_D + 2
_G_C = _G_S + 1
_G_SDOT = _G_S + 2
_G_SOR = _G_S + 3
_G_CROSS = _G_S + 4
_G_STD = _G_S + 5
_G_THETA = _G_S + 6
_N_ROWS = _G_S + 7


# --- row arithmetic on W -------------------------------------------------------------------


@jit
def _scale(W: FloatArray, out: int, a: float, i: int) -> None:
    """W[out] = a W[i]."""
    for k in range(N_STATE):
        W[out, k] = a * W[i, k]


@jit
def _comb2(W: FloatArray, out: int, a: float, i: int, b: float, j: int) -> None:
    """W[out] = a W[i] + b W[j] (out may be i or j)."""
    for k in range(N_STATE):
        W[out, k] = a * W[i, k] + b * W[j, k]


@jit
def _comb3(W: FloatArray, out: int, a: float, i: int, b: float, j: int, c: float, l: int) -> None:
    """W[out] = a W[i] + b W[j] + c W[l] (out may be any of them)."""
    for k in range(N_STATE):
        W[out, k] = a * W[i, k] + b * W[j, k] + c * W[l, k]


@jit
def _axpy(W: FloatArray, out: int, a: float, i: int) -> None:
    """W[out] += a W[i]."""
    for k in range(N_STATE):
        W[out, k] += a * W[i, k]


@jit
def _rotate_to_body(
    W: FloatArray, c: float, s: float, b0: float, b1: float, i0: int, i1: int, out0: int, out1: int
) -> None:
    """Rows out0, out1 of the planar part of b = J^T(psi) w (kinematics.body_from_earth), from
    the rows i0, i1 of w0, w1 and the values b0, b1.

    b0 = c w0 + s w1 and b1 = -s w0 + c w1 (c, s = cos psi, sin psi), so
    d b0 = c d w0 + s d w1 + b1 d psi and d b1 = -s d w0 + c d w1 - b0 d psi.
    """
    for k in range(N_STATE):
        g0, g1 = W[i0, k], W[i1, k]
        W[out0, k] = c * g0 + s * g1
        W[out1, k] = -s * g0 + c * g1
    W[out0, PSI] += b1
    W[out1, PSI] -= b0


# --- eq. (5): approach angle ----------------------------------------------------------------


@jit
def _approach_angle_rows(
    W: FloatArray, ex: float, ey: float, dex: float, dey: float, psi_d: float, psi_d_dot: float, p: FloatArray
) -> None:
    """Rows _G_PSI_ALPHA and _G_PSI_ALPHA_DOT: psi_alpha (5) and its time derivative, as
    ppc.approach_angle computes them.

    e_x = x - x_d and e_y = y - y_d have unit gradients (columns X, Y); de_x/dt, de_y/dt are
    x_dot - dx_d, y_dot - dy_d, so their rows are W[X], W[Y]. theta's own gradient,
    (e_x d e_y - e_y d e_x) / rho^2, is singular at e = 0; it enters psi_alpha multiplied by
    s = tanh(rho^2 / delta), so s d theta is formed as (s / rho^2)(e_x d e_y - e_y d e_x) with
    the series for s / rho^2 that approach_angle uses.
    """
    delta = p[P_DELTA]
    rho2 = ex * ex + ey * ey
    q = rho2 / delta
    s = math.tanh(q)
    ds = 1.0 - s * s
    # s = tanh(rho^2 / delta): d s = (1 - s^2) (2 e_x d e_x + 2 e_y d e_y) / delta
    W[_G_S, X] = ds * 2.0 * ex / delta
    W[_G_S, Y] = ds * 2.0 * ey / delta
    # ds/dt = 2 (1 - s^2) c / delta with c = e_x de_x/dt + e_y de_y/dt
    cc = ex * dex + ey * dey
    _comb2(W, _G_C, ex, X, ey, Y)
    W[_G_C, X] += dex
    W[_G_C, Y] += dey
    sdot = ds * 2.0 * cc / delta
    _comb2(W, _G_SDOT, 2.0 * ds / delta, _G_C, -4.0 * s * cc / delta, _G_S)
    # s / rho^2, by the branch approach_angle takes
    if q < 1e-4:
        sor = (1.0 - q * q / 3.0) / delta
        # d sor = -(2 q / 3) d q / delta, d q = d rho^2 / delta
        k = -(2.0 * q / 3.0) / (delta * delta)
        W[_G_SOR, X] = k * 2.0 * ex
        W[_G_SOR, Y] = k * 2.0 * ey
    else:
        sor = s / rho2
        # d (s / rho^2) = (d s - sor d rho^2) / rho^2
        W[_G_SOR, X] = (W[_G_S, X] - sor * 2.0 * ex) / rho2
        W[_G_SOR, Y] = (W[_G_S, Y] - sor * 2.0 * ey) / rho2
    # s theta_dot = sor w, w = e_x de_y/dt - e_y de_x/dt
    w = ex * dey - ey * dex
    _comb2(W, _G_CROSS, ex, Y, -ey, X)
    W[_G_CROSS, X] += dey
    W[_G_CROSS, Y] -= dex
    _comb2(W, _G_STD, w, _G_SOR, sor, _G_CROSS)
    # d theta = (e_x d e_y - e_y d e_x) / rho^2 (both readings of theta); 0 at e = 0 exactly
    if rho2 > 0.0:
        W[_G_THETA, X] = -ey / rho2
        W[_G_THETA, Y] = ex / rho2
    if int(p[P_APPROACH]) == APPROACH_LITERAL:
        theta = math.atan2(ey, ex)
    else:
        theta = math.atan2(-ey, -ex)
    pa, pad = _G_PSI_ALPHA, _G_PSI_ALPHA_DOT
    if int(p[P_BLEND]) == BLEND_LITERAL:
        # psi_alpha = theta s + psi_d (1 - s)
        _scale(W, pa, theta - psi_d, _G_S)
        W[pa, X] -= sor * ey  # s d theta
        W[pa, Y] += sor * ex
        # psi_alpha_dot = s theta_dot + theta s_dot + psi_d_dot (1 - s) - psi_d s_dot
        _comb3(W, pad, 1.0, _G_STD, theta - psi_d, _G_SDOT, -psi_d_dot, _G_S)
        _axpy(W, pad, sdot, _G_THETA)
    else:
        gap = wrap_angle(theta - psi_d)
        # psi_alpha = psi_d + s gap, d gap = d theta
        _scale(W, pa, gap, _G_S)
        W[pa, X] -= sor * ey
        W[pa, Y] += sor * ex
        # psi_alpha_dot = psi_d_dot + s_dot gap + s theta_dot - s psi_d_dot
        _comb3(W, pad, gap, _G_SDOT, 1.0, _G_STD, -psi_d_dot, _G_S)
        _axpy(W, pad, sdot, _G_THETA)


# --- eqs. (14)-(15): error map ------------------------------------------------------------


@jit
def _error_map_partials(
    t: float, e: float, p: FloatArray, j: int
) -> tuple[float, float, float, float, float]:
    """(z1, P, Q, dP/de, dQ/de) of axis j: z1 of (14), P = dz1/de and Q of (15).

    With D = (ebar - e)(e + elow), D' = dD/de = ebar - elow - 2 e and P = (e^2 + ebar elow)/D^2:
        dP/de = (2 e - 2 P D D') / D^2
        dQ/de = (-2 e (ebar_dot - elow_dot) - (ebar_dot elow + ebar elow_dot)) / D^2 - 2 Q D'/D
    """
    eb, el, deb, delo = funnel.bounds(t, p, j)
    z1 = funnel.error_map(e, eb, el)
    P, Q = funnel.error_map_jacobian(e, eb, el, deb, delo)
    den = (eb - e) * (e + el)
    dden = eb - el - 2.0 * e
    d2 = den * den
    dP = (2.0 * e - 2.0 * P * den * dden) / d2
    dQ = (-2.0 * e * (deb - delo) - (deb * el + eb * delo)) / d2 - 2.0 * Q * dden / den
    return z1, P, Q, dP, dQ


# --- eq. (24): the bounding function --------------------------------------------------------


@jit
def _spectral_sensitivity(
    m00: float, m01: float, m10: float, m11: float, m20: float, m21: float, m22: float
) -> tuple[float, float, float, float, float, float, float]:
    """d sigma_max / d m_ij of A = [[m00, m01, 0], [m10, m11, 0], [m20, m21, m22]].

    sigma_max^2 is the largest eigenvalue lambda of A^T A; for a simple lambda with unit
    eigenvector v and u = A v / sigma, d sigma = u^T dA v, i.e. d sigma / d m_ij = u_i v_j.
    v is the largest cross product of two rows of A^T A - lambda I (they span the plane
    orthogonal to v). Where the largest eigenvalue is double (a kink of the norm) v is any unit
    vector orthogonal to the largest row; where A^T A = lambda I, ppc._sym3_max_eig returns
    trace/3, whose gradient gives d sigma / d m_ij = m_ij / (3 sigma).
    """
    scale = max(abs(m00), max(abs(m01), max(abs(m10), max(abs(m11), max(abs(m20), max(abs(m21), abs(m22)))))))
    if scale == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # the gradient of a norm is scale-free: work on A / max |A_ij|
    m00, m01, m10, m11 = m00 / scale, m01 / scale, m10 / scale, m11 / scale
    m20, m21, m22 = m20 / scale, m21 / scale, m22 / scale
    a00 = m00 * m00 + m10 * m10 + m20 * m20
    a01 = m00 * m01 + m10 * m11 + m20 * m21
    a02 = m20 * m22
    a11 = m01 * m01 + m11 * m11 + m21 * m21
    a12 = m21 * m22
    a22 = m22 * m22
    lam = _sym3_max_eig(a00, a01, a02, a11, a12, a22)
    if lam <= 0.0:  # phi1_norm's max(0, lambda) takes the constant 0
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    sigma = math.sqrt(lam)
    b00, b11, b22 = a00 - lam, a11 - lam, a22 - lam
    # the three cross products of the rows (b00, a01, a02), (a01, b11, a12), (a02, a12, b22)
    c01 = (a01 * a12 - a02 * b11, a02 * a01 - b00 * a12, b00 * b11 - a01 * a01)
    c02 = (a01 * b22 - a02 * a12, a02 * a02 - b00 * b22, b00 * a12 - a01 * a02)
    c12 = (b11 * b22 - a12 * a12, a12 * a02 - a01 * b22, a01 * a12 - b11 * a02)
    n01 = c01[0] ** 2 + c01[1] ** 2 + c01[2] ** 2
    n02 = c02[0] ** 2 + c02[1] ** 2 + c02[2] ** 2
    n12 = c12[0] ** 2 + c12[1] ** 2 + c12[2] ** 2
    if n01 >= n02 and n01 >= n12:
        vv, nv = c01, n01
    elif n02 >= n12:
        vv, nv = c02, n02
    else:
        vv, nv = c12, n12
    if nv <= 1e-24:
        # a repeated largest eigenvalue: B = A^T A - lambda I has rank <= 1
        r0 = b00 * b00 + a01 * a01 + a02 * a02
        r1 = a01 * a01 + b11 * b11 + a12 * a12
        r2 = a02 * a02 + a12 * a12 + b22 * b22
        if r0 >= r1 and r0 >= r2:
            row, nrow = (b00, a01, a02), r0
        elif r1 >= r2:
            row, nrow = (a01, b11, a12), r1
        else:
            row, nrow = (a02, a12, b22), r2
        if nrow <= 1e-24:
            # A^T A = lambda I: _sym3_max_eig returned trace / 3
            k = 1.0 / (3.0 * sigma)
            return k * m00, k * m01, k * m10, k * m11, k * m20, k * m21, k * m22
        # a unit vector orthogonal to the row: its cross product with the axis it leans on least
        ax0, ax1, ax2 = abs(row[0]), abs(row[1]), abs(row[2])
        if ax0 <= ax1 and ax0 <= ax2:
            vv = (0.0, row[2], -row[1])
        elif ax1 <= ax2:
            vv = (-row[2], 0.0, row[0])
        else:
            vv = (row[1], -row[0], 0.0)
        nv = vv[0] ** 2 + vv[1] ** 2 + vv[2] ** 2
    inv = 1.0 / math.sqrt(nv)
    v0, v1, v2 = vv[0] * inv, vv[1] * inv, vv[2] * inv
    # u = A v / sigma
    u0 = (m00 * v0 + m01 * v1) / sigma
    u1 = (m10 * v0 + m11 * v1) / sigma
    u2 = (m20 * v0 + m21 * v1 + m22 * v2) / sigma
    return u0 * v0, u0 * v1, u1 * v0, u1 * v1, u2 * v0, u2 * v1, u2 * v2


@jit
def phi1_norm_gradient(
    u: float, v: float, r: float, xd1: float, xd2: float, xd3: float, use_fro: bool
) -> PhiGradient:
    """d ||phi_1|| / d (u, v, r, X_d1', X_d2', X_d3') of ppc.phi1_norm, eq. (22).

    The spectral norm is differentiated through its singular vectors
    (:func:`_spectral_sensitivity`), not by finite differences of ppc.bounding_function, and
    not through the closed-form eigenvalue, whose acos has an infinite slope where the two
    smaller eigenvalues meet (a point where the largest is still smooth). Why: it costs about
    two bounding_function calls, where central differences of phi would cost 12 (~2 RHS
    calls); and it is exact up to rounding: u_i v_j agree with numpy's SVD to ~1e-14, growing
    as eps / gap near a repeated largest singular value (1e-12 at a relative gap of 1e-3),
    while central differences of phi are good to ~1e-8 at best (tests/sim_core/test_jacobian.py
    checks it against both).
    """
    # phi_1 = [[X_d1', -v r, 0], [u r, X_d2', 0], [-u v, u v, X_d3']]
    m00, m01 = xd1, -v * r
    m10, m11 = u * r, xd2
    m20, m21, m22 = -u * v, u * v, xd3
    if use_fro:
        n = phi1_norm(u, v, r, xd1, xd2, xd3, True)
        if n == 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        g00, g01, g10, g11 = m00 / n, m01 / n, m10 / n, m11 / n
        g20, g21, g22 = m20 / n, m21 / n, m22 / n
    else:
        g00, g01, g10, g11, g20, g21, g22 = _spectral_sensitivity(m00, m01, m10, m11, m20, m21, m22)
    # chain rule through m01 = -v r, m10 = u r, m20 = -u v, m21 = u v
    return (
        g10 * r - g20 * v + g21 * v,
        -g01 * r - g20 * u + g21 * u,
        -g01 * v + g10 * u,
        g00,
        g11,
        g22,
    )


@jit
def _abs_slope(x: float) -> float:
    """d|x|/dx, +1 at 0."""
    return 1.0 if x >= 0.0 else -1.0


@jit
def bounding_function_gradient(nu: Vec3Like, xd_dot: Vec3Like, p: FloatArray) -> PhiGradient:
    """d phi / d (u, v, r, X_d1', X_d2', X_d3') of ppc.bounding_function, eq. (24)."""
    u, v, r = nu[0], nu[1], nu[2]
    use_fro = int(p[P_NORM]) == NORM_FRO
    du, dv, dr, dx1, dx2, dx3 = phi1_norm_gradient(u, v, r, xd_dot[0], xd_dot[1], xd_dot[2], use_fro)
    if use_fro:
        # ||phi_2|| = sqrt(u^2 + v^2 + r^2), ||phi_3|| = sqrt(u^4 + v^4 + r^4)
        n2 = math.sqrt(u * u + v * v + r * r)
        if n2 > 0.0:
            du += u / n2
            dv += v / n2
            dr += r / n2
        n3 = math.sqrt(u**4 + v**4 + r**4)
        if n3 > 0.0:
            du += 2.0 * u**3 / n3
            dv += 2.0 * v**3 / n3
            dr += 2.0 * r**3 / n3
    else:
        # ||phi_2|| = max(|u|, max(|v|, |r|)), ||phi_3|| = max(u^2, max(v^2, r^2)): the same
        # argument wins both (numba's max keeps the first one unless a later one is larger)
        au, av, ar = abs(u), abs(v), abs(r)
        if max(av, ar) > au:
            if ar > av:
                dr += _abs_slope(r) + 2.0 * r
            else:
                dv += _abs_slope(v) + 2.0 * v
        else:
            du += _abs_slope(u) + 2.0 * u
    return du, dv, dr, dx1, dx2, dx3


# --- eqs. (25)-(34): Step 2 -------------------------------------------------------------------


@jit
def _step2_rows(
    y: FloatArray, xd_dot: Vec3Like, feedback: Vec3Like, p: FloatArray, W: FloatArray
) -> tuple[float, float]:
    """Step 2 of the design (ppc.step2): the rows LAMBDA2, CHI2, MHAT, THETA_HAT and the rows
    _G_TAU_U, _G_TAU_R of the unsaturated tau_u, tau_r; returns (tau_u, tau_r).

    Reads the rows of X_d_dot (W[XD0 + j]) and of the feedback (W[_G_FB + j]).
    """
    u, v, r = y[U], y[V], y[R]
    K2 = p[P_K2]
    lam2 = y[LAMBDA2]
    chi2 = y[CHI2]
    theta_hat = y[THETA_HAT]
    th = math.tanh(lam2)
    dth = 1.0 - th * th
    # (25): zbar2 = nu - X_d + K2 [0, tanh(lambda2), 0]
    zb = (u - y[XD0], v - y[XD0 + 1] + K2 * th, r - y[XD0 + 2])
    zb0, zb1, zb2 = _G_ZB, _G_ZB + 1, _G_ZB + 2
    W[zb0, U], W[zb0, XD0] = 1.0, -1.0
    W[zb1, V], W[zb1, XD0 + 1], W[zb1, LAMBDA2] = 1.0, -1.0, K2 * dth
    W[zb2, R], W[zb2, XD0 + 2] = 1.0, -1.0
    # (24): phi(nu, X_d_dot)
    phi = bounding_function((u, v, r), xd_dot, p)
    phi2 = phi * phi
    du, dv, dr, dx1, dx2, dx3 = bounding_function_gradient((u, v, r), xd_dot, p)
    _comb3(W, _G_PHI, dx1, XD0, dx2, XD0 + 1, dx3, XD0 + 2)
    W[_G_PHI, U] += du
    W[_G_PHI, V] += dv
    W[_G_PHI, R] += dr
    # common bracket of (28) and (32): g = -K3 zbar2 - feedback - Theta_hat phi^2 zbar2, with
    # K3 = [[k11, k12, 0], [-k12, k22, -k23], [0, k23, k33]] (ppc.k3_times)
    k11, k12, k22, k23, k33 = p[P_K3_11], p[P_K3_12], p[P_K3_22], p[P_K3_23], p[P_K3_33]
    tp = theta_hat * phi2
    g0_, g1_, g2_ = _G_G, _G_G + 1, _G_G + 2
    _comb3(W, g0_, -(k11 + tp), zb0, -k12, zb1, -1.0, _G_FB)
    _comb3(W, g1_, k12, zb0, -(k22 + tp), zb1, k23, zb2)
    _axpy(W, g1_, -1.0, _G_FB + 1)
    _comb3(W, g2_, -k23, zb1, -(k33 + tp), zb2, -1.0, _G_FB + 2)
    # d (Theta_hat phi^2 zbar2_i) also has phi^2 zbar2_i d Theta_hat + 2 Theta_hat phi zbar2_i d phi
    for i in range(3):
        _axpy(W, _G_G + i, -2.0 * theta_hat * phi * zb[i], _G_PHI)
        W[_G_G + i, THETA_HAT] -= phi2 * zb[i]
    g0 = -(k11 * zb[0] + k12 * zb[1]) - feedback[0] - tp * zb[0]
    g1 = -(-k12 * zb[0] + k22 * zb[1] - k23 * zb[2]) - feedback[1] - tp * zb[1]
    g2 = -(k23 * zb[1] + k33 * zb[2]) - feedback[2] - tp * zb[2]
    # (28): xi_bar2 = g_2 + gamma Lambda_2 lambda2, Lambda_2 = 1 - tanh^2(lambda2)
    gamma = p[P_GAMMA]
    xi_bar2 = g1 + gamma * dth * lam2
    _scale(W, _G_XI_BAR, 1.0, g1_)
    # d (Lambda_2 lambda2) / d lambda2 = Lambda_2 - 2 tanh Lambda_2 lambda2
    W[_G_XI_BAR, LAMBDA2] += gamma * (dth - 2.0 * th * dth * lam2)
    # (27), (29): xi_2 = N_2(chi2) xi_bar2, N_2' = 2 chi cos chi - chi^2 sin chi
    n2 = nussbaum(chi2)
    dn2 = 2.0 * chi2 * math.cos(chi2) - chi2 * chi2 * math.sin(chi2)
    # (26): lambda2_dot = (-gamma lambda2 + xi_2) / K2
    _scale(W, LAMBDA2, n2 / K2, _G_XI_BAR)
    W[LAMBDA2, CHI2] += dn2 * xi_bar2 / K2
    W[LAMBDA2, LAMBDA2] -= gamma / K2
    # (30): chi2_dot = gamma_chi zbar2_2 xi_bar2
    _comb2(W, CHI2, p[P_GAMMA_CHI] * xi_bar2, zb1, p[P_GAMMA_CHI] * zb[1], _G_XI_BAR)
    # (33): m_hat_jj' = -H_j (tau_bar_j zbar2_j + Omega_j m_hat_jj), tau_bar = L2 g
    h0, h1, h2 = p[P_H], p[P_H + 1], p[P_H + 2]
    _comb2(W, MHAT0, -h0 * zb[0], g0_, -h0 * g0, zb0)
    W[MHAT0, MHAT0] -= h0 * p[P_OMEGA]
    W[MHAT0 + 1, MHAT0 + 1] = -h1 * p[P_OMEGA + 1]
    _comb2(W, MHAT0 + 2, -h2 * zb[2], g2_, -h2 * g2, zb2)
    W[MHAT0 + 2, MHAT0 + 2] -= h2 * p[P_OMEGA + 2]
    # (34): Theta_hat' = Gamma [phi^2 ||zbar2||^2 - sigma Theta_hat]
    gam = p[P_GAMMA_THETA]
    zz = zb[0] ** 2 + zb[1] ** 2 + zb[2] ** 2
    k = 2.0 * gam * phi2
    _comb3(W, THETA_HAT, k * zb[0], zb0, k * zb[1], zb1, k * zb[2], zb2)
    _axpy(W, THETA_HAT, 2.0 * gam * phi * zz, _G_PHI)
    W[THETA_HAT, THETA_HAT] -= gam * p[P_SIGMA]
    # (32): tau = M_hat L2 g: tau_u = m11_hat g_1, tau_r = m33_hat g_3
    m_hat0, m_hat2 = y[MHAT0], y[MHAT0 + 2]
    _scale(W, _G_TAU_U, m_hat0, g0_)
    W[_G_TAU_U, MHAT0] += g0
    _scale(W, _G_TAU_R, m_hat2, g2_)
    W[_G_TAU_R, MHAT0 + 2] += g2
    return m_hat0 * g0, m_hat2 * g2


# --- actuators, disturbance, vehicle ---------------------------------------------------------


@jit
def _clipped(tau: float, limit: float) -> bool:
    """True where closed_loop.saturate returns the limit (|tau| >= limit > 0): a flat branch.

    saturate is min(limit, max(-limit, tau)): numba's max/min keep their first argument
    unless the second is strictly larger/smaller, so tau = +-limit takes the constant.
    """
    return limit > 0.0 and not (-limit < tau < limit)


@jit
def _damping_slope(x: float, linear: float, quadratic: float) -> float:
    """d/dx of (linear + quadratic |x|) x, the damping force of one axis."""
    return linear + 2.0 * quadratic * abs(x)


@jit
def _disturbance_rows(
    t: float, psi: float, nu: Vec3Like, p: FloatArray, tab: FloatArray, W: FloatArray
) -> None:
    """Rows _G_D, _G_D + 1 of d_1, d_2 of disturbance.body_disturbance (d_3 never depends on y).

    paper-49/-50: d = k J^T(psi) f(t), so d d_1 / d psi = d_2 and d d_2 / d psi = -d_1.
    current, gauss-markov: d_j = D_j(nu_j) nu_j - D_j(nu_r,j) nu_r,j with
    nu_r = nu - J^T(psi) [V_cx, V_cy, 0] (V_c a function of t only); the body-frame current
    (u_c, v_c) has d u_c / d psi = v_c and d v_c / d psi = -u_c.
    """
    kind = int(p[P_DIST_KIND])
    if kind == DIST_PAPER49 or kind == DIST_PAPER50:
        d = body_disturbance(t, psi, nu, p, tab)
        W[_G_D, PSI] = d[1]
        W[_G_D + 1, PSI] = -d[0]
        return
    if kind == DIST_CURRENT:
        speed, direction = p[P_CURRENT_SPEED], p[P_CURRENT_DIRECTION]
        vcx, vcy = speed * math.cos(direction), speed * math.sin(direction)
    elif kind == DIST_GAUSS_MARKOV:
        vcx, vcy = gauss_markov_velocity(t, tab, int(p[P_TAB_DIST]))
    else:
        return
    ucb, vcb, _ = body_from_earth(psi, vcx, vcy, 0.0)
    ur, vr = nu[0] - ucb, nu[1] - vcb
    s0, s0r = _damping_slope(nu[0], p[P_XU], p[P_XUU]), _damping_slope(ur, p[P_XU], p[P_XUU])
    s1, s1r = _damping_slope(nu[1], p[P_YV], p[P_YVV]), _damping_slope(vr, p[P_YV], p[P_YVV])
    # d_1 = f_1(u) - f_1(u - u_c), d u_c = v_c d psi
    W[_G_D, U] = s0 - s0r
    W[_G_D, PSI] = s0r * vcb
    # d_2 = f_2(v) - f_2(v - v_c), d v_c = -u_c d psi
    W[_G_D + 1, V] = s1 - s1r
    W[_G_D + 1, PSI] = -s1r * ucb


# --- the closed loop ----------------------------------------------------------------------


@jit
def closed_loop_jacobian(t: float, y: FloatArray, p: FloatArray, tab: FloatArray, jac: FloatArray) -> None:
    """Write d(dy/dt)/dy (N_STATE x N_STATE) of closed_loop at (t, y) into jac.

    jac[i, j] is d(dy_i/dt)/dy_j, states indexed as in :mod:`sim_core.layout`.
    """
    W = np.zeros((_N_ROWS, N_STATE))
    # reference and desired heading: functions of t only
    xd, yd, dxd, dyd, ddxd, ddyd = position_reference(t, p, tab)
    psi_d, psi_d_dot = desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)
    psi, u, v, r = y[PSI], y[U], y[V], y[R]
    J = rotation(psi)
    c, s = J[0][0], J[1][0]
    # (1): eta_dot = J(psi) nu; its rows are also those of de_x/dt, de_y/dt in (4)
    xdot, ydot, _ = earth_from_body(psi, u, v, r)
    W[X, PSI], W[X, U], W[X, V] = -ydot, c, -s
    W[Y, PSI], W[Y, U], W[Y, V] = xdot, s, c
    W[PSI, R] = 1.0

    # --- the law: e, psi_alpha (4)-(5), alpha (17) or (52), X_d_dot (18), feedback --------
    e, eta_alpha_dot, _ = tracking_error(y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p)
    _approach_angle_rows(W, e[0], e[1], xdot - dxd, ydot - dyd, psi_d, psi_d_dot, p)
    # e = eta - eta_alpha (4); wrapping e_psi does not change its slope
    e0, e1, e2 = _G_E, _G_E + 1, _G_E + 2
    W[e0, X] = 1.0
    W[e1, Y] = 1.0
    _scale(W, e2, -1.0, _G_PSI_ALPHA)
    W[e2, PSI] += 1.0
    w0, w1, w2 = _G_W, _G_W + 1, _G_W + 2
    f0, f1, f2 = _G_FB_EARTH, _G_FB_EARTH + 1, _G_FB_EARTH + 2
    k1 = (p[P_K1], p[P_K1 + 1], p[P_K1 + 2])
    if int(p[P_LAW]) == LAW_COM:
        # (52): w = -K1 e + eta_alpha_dot; eta_alpha_dot = (dx_d, dy_d, psi_alpha_dot)
        _scale(W, w0, -k1[0], e0)
        _scale(W, w1, -k1[1], e1)
        _comb2(W, w2, -k1[2], e2, 1.0, _G_PSI_ALPHA_DOT)
        alpha = com_intermediate_control(psi, e, eta_alpha_dot, p)
        # (51): feedback J^T(psi) e
        fe = e
        for j in range(3):
            _scale(W, _G_FB_EARTH + j, 1.0, _G_E + j)
    else:
        z0, P0, Q0, dP0, dQ0 = _error_map_partials(t, e[0], p, 0)
        z1, P1, Q1, dP1, dQ1 = _error_map_partials(t, e[1], p, 1)
        z2, P2, Q2, dP2, dQ2 = _error_map_partials(t, e[2], p, 2)
        # (17): w_j = (-K1_j z1_j - Q_j) / P_j + eta_alpha_dot_j - P_j z1_j, a function of
        # e_j (through z1_j, P_j = dz1_j/de_j and Q_j) and of eta_alpha_dot_j:
        # dw_j/de_j = -K1_j - Q_j'/P_j + (K1_j z1_j + Q_j) P_j'/P_j^2 - z1_j P_j' - P_j^2
        dw0 = -k1[0] - dQ0 / P0 + (k1[0] * z0 + Q0) * dP0 / (P0 * P0) - z0 * dP0 - P0 * P0
        dw1 = -k1[1] - dQ1 / P1 + (k1[1] * z1 + Q1) * dP1 / (P1 * P1) - z1 * dP1 - P1 * P1
        dw2 = -k1[2] - dQ2 / P2 + (k1[2] * z2 + Q2) * dP2 / (P2 * P2) - z2 * dP2 - P2 * P2
        _scale(W, w0, dw0, e0)
        _scale(W, w1, dw1, e1)
        _comb2(W, w2, dw2, e2, 1.0, _G_PSI_ALPHA_DOT)
        alpha = intermediate_control(psi, (z0, z1, z2), (P0, P1, P2), (Q0, Q1, Q2), eta_alpha_dot, p)
        # (32): feedback J^T(psi) P z1, d (P_j z1_j) / de_j = P_j' z1_j + P_j^2
        fe = (P0 * z0, P1 * z1, P2 * z2)
        _scale(W, f0, dP0 * z0 + P0 * P0, e0)
        _scale(W, f1, dP1 * z1 + P1 * P1, e1)
        _scale(W, f2, dP2 * z2 + P2 * P2, e2)
    # alpha = J^T(psi) w
    _rotate_to_body(W, c, s, alpha[0], alpha[1], w0, w1, _G_ALPHA, _G_ALPHA + 1)
    _scale(W, _G_ALPHA + 2, 1.0, w2)
    # (18): X_d_dot = (alpha - X_d) / T_d
    td = p[P_TD]
    for j in range(3):
        _scale(W, XD0 + j, 1.0 / td, _G_ALPHA + j)
        W[XD0 + j, XD0 + j] -= 1.0 / td
    xd_dot = filter_rate(alpha, y, p)
    feedback = body_from_earth(psi, fe[0], fe[1], fe[2])
    _rotate_to_body(W, c, s, feedback[0], feedback[1], f0, f1, _G_FB, _G_FB + 1)
    _scale(W, _G_FB + 2, 1.0, f2)

    # --- Step 2 (25)-(34), then the actuators -------------------------------------------
    tau_u, tau_r = _step2_rows(y, xd_dot, feedback, p, W)
    if _clipped(tau_u, p[P_TAU_U_MAX]):
        W[_G_TAU_U, :] = 0.0
    if _clipped(tau_r, p[P_TAU_R_MAX]):
        W[_G_TAU_R, :] = 0.0

    # --- disturbance, then (2) --------------------------------------------------------------
    _disturbance_rows(t, psi, (u, v, r), p, tab, W)
    m11, m22, m33 = p[P_M11], p[P_M22], p[P_M33]
    # (2): m11 u' = tau_u + d_1 + m22 v r - d11(u) u
    _comb2(W, U, 1.0 / m11, _G_TAU_U, 1.0 / m11, _G_D)
    W[U, U] -= _damping_slope(u, p[P_XU], p[P_XUU]) / m11
    W[U, V] += m22 * r / m11
    W[U, R] += m22 * v / m11
    # m22 v' = d_2 - m11 u r - d22(v) v
    _scale(W, V, 1.0 / m22, _G_D + 1)
    W[V, U] -= m11 * r / m22
    W[V, V] -= _damping_slope(v, p[P_YV], p[P_YVV]) / m22
    W[V, R] -= m11 * u / m22
    # m33 r' = tau_r + d_3 - (m22 - m11) u v - d33(r) r; d_3 has no state derivative
    _scale(W, R, 1.0 / m33, _G_TAU_R)
    W[R, U] -= (m22 - m11) * v / m33
    W[R, V] -= (m22 - m11) * u / m33
    W[R, R] -= _damping_slope(r, p[P_NR], p[P_NRR]) / m33
    for i in range(N_STATE):
        for j in range(N_STATE):
            jac[i, j] = W[i, j]
