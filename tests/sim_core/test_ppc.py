"""Pieces of the control law in sim_core/ppc.py: approach angle (5), angle wrapping,
Nussbaum function (29) and the norms of the bounding function (24)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from sim_core import layout as L
from sim_core import ppc

from ._numdiff import d1

EPS = np.finfo(float).eps

# --- approach angle (5) and its derivative (NOTES items 2 and 6) ---------------------------

OPTIONS = [(a, b) for a in (L.APPROACH_TOWARD, L.APPROACH_LITERAL) for b in (L.BLEND_WRAP, L.BLEND_LITERAL)]


def _p(approach, blend, delta):
    p = np.zeros(L.N_PARAM)
    p[L.P_APPROACH], p[L.P_BLEND], p[L.P_DELTA] = approach, blend, delta
    return p


def _theta(approach, ex, ey):
    """The direction the law uses, typed from NOTES item 2."""
    return math.atan2(ey, ex) if approach == L.APPROACH_LITERAL else math.atan2(-ey, -ex)


@st.composite
def trajectories(draw):
    """Smooth e_x(t), e_y(t), psi_d(t): offsets plus one sinusoid each (values, rates)."""
    c = [draw(st.floats(-3.0, 3.0)) for _ in range(3)]
    a = [draw(st.floats(0.0, 1.5)) for _ in range(3)]
    w = [draw(st.floats(0.1, 2.0)) for _ in range(3)]
    ph = [draw(st.floats(0.0, 2 * math.pi)) for _ in range(3)]

    def at(t):
        return tuple(c[i] + a[i] * math.sin(w[i] * t + ph[i]) for i in range(3))

    def rate(t):
        return tuple(a[i] * w[i] * math.cos(w[i] * t + ph[i]) for i in range(3))

    return at, rate


@pytest.mark.parametrize("approach,blend", OPTIONS)
@given(traj=trajectories(), t=st.floats(0.0, 10.0), delta=st.floats(0.05, 5.0))
def test_approach_angle_rate_matches_finite_difference(approach, blend, traj, t, delta):
    at, rate = traj
    p = _p(approach, blend, delta)
    h = 1e-5

    def psi_alpha(s):
        ex, ey, psi_d = at(s)
        dex, dey, psi_d_dot = rate(s)
        return ppc.approach_angle(ex, ey, dex, dey, psi_d, psi_d_dot, p)[0]

    # keep the FD stencil [t - 2h, t + 2h] away from the two discontinuities of (5):
    # the atan2 branch cut of theta (literal blend) and the wrap of theta - psi_d (wrap blend)
    for s in (t - 3 * h, t, t + 3 * h):
        ex, ey, psi_d = at(s)
        assume(ex * ex + ey * ey > 1e-2)
        th = _theta(approach, ex, ey)
        if blend == L.BLEND_LITERAL:
            assume(abs(abs(th) - math.pi) > 0.05)
        else:
            assume(abs(abs(ppc.wrap_angle(th - psi_d)) - math.pi) > 0.05)
    ex, ey, psi_d = at(t)
    dex, dey, psi_d_dot = rate(t)
    value, value_dot = ppc.approach_angle(ex, ey, dex, dey, psi_d, psi_d_dot, p)
    fd = float(d1(psi_alpha, t, h))
    # rounding of the stencil ~ eps |psi_alpha| / h ~ 1e-10; truncation h^4 |psi_alpha^(5)|
    # is negligible for these rates (w <= 2, 1/delta <= 20, rho >= 0.1); rel. 1e-6 covers both
    assert abs(value_dot - fd) <= 1e-6 * (1.0 + abs(fd))
    # and the value is eq. (5) with the chosen reading (the same few operations: ulps)
    s = math.tanh((ex * ex + ey * ey) / delta)
    th = _theta(approach, ex, ey)
    if blend == L.BLEND_LITERAL:
        expected = th * s + psi_d * (1.0 - s)
    else:
        expected = psi_d + s * ppc.wrap_angle(th - psi_d)
    assert math.isclose(value, expected, rel_tol=1e-12, abs_tol=1e-12)


@pytest.mark.parametrize("approach,blend", OPTIONS)
@given(
    psi_d=st.floats(-4.0, 4.0),
    psi_d_dot=st.floats(-1.0, 1.0),
    dex=st.floats(-2.0, 2.0),
    dey=st.floats(-2.0, 2.0),
    delta=st.floats(0.01, 5.0),
    direction=st.floats(0.0, 2 * math.pi),
)
def test_approach_angle_limit_at_zero_error(approach, blend, psi_d, psi_d_dot, dex, dey, delta, direction):
    p = _p(approach, blend, delta)
    # exactly at e = 0 (atan2(0, 0) is where the 0/0 would be)
    value, value_dot = ppc.approach_angle(0.0, 0.0, dex, dey, psi_d, psi_d_dot, p)
    assert value == psi_d
    # s = ds = 0 exactly there, so every other term of the rate is an exact 0
    assert math.isfinite(value_dot) and value_dot == psi_d_dot
    # approaching 0 from any direction, with s = tanh(rho^2 / delta) <= rho^2 / delta:
    # |psi_alpha - psi_d| <= s |theta - psi_d| <= s (pi + |psi_d|), and the rate terms are
    # ds * gap <= 2 rho |de| / delta * (pi + |psi_d|), s theta_dot <= rho |de| / delta and
    # s psi_d_dot <= rho^2 / delta |psi_d_dot|: all vanish with rho
    for rho in (1e-3, 1e-6, 1e-9):
        ex, ey = rho * math.cos(direction), rho * math.sin(direction)
        v, vd = ppc.approach_angle(ex, ey, dex, dey, psi_d, psi_d_dot, p)
        s = rho * rho / delta
        de = abs(dex) + abs(dey)
        # + a few ulps of the terms that are added
        assert abs(v - psi_d) <= s * (math.pi + abs(psi_d)) + 4 * EPS * (1.0 + abs(psi_d))
        bound = (rho * de / delta) * (2.0 * (math.pi + abs(psi_d)) + 1.0) + s * abs(psi_d_dot)
        assert abs(vd - psi_d_dot) <= bound + 4 * EPS * (1.0 + abs(psi_d_dot))


def test_approach_angle_options_differ_where_notes_say():
    """NOTES item 2: at eta(0) = (-2, 2, 0) on the paper's reference, literal points away."""
    # e = eta - eta_d = (-2, 2) at t = 0; small delta so that s ~ 1
    ex, ey = -2.0, 2.0
    toward = ppc.approach_angle(ex, ey, 0.0, 0.0, 0.2456, 0.0, _p(L.APPROACH_TOWARD, L.BLEND_WRAP, 1.0))[0]
    literal = ppc.approach_angle(ex, ey, 0.0, 0.0, 0.2456, 0.0, _p(L.APPROACH_LITERAL, L.BLEND_WRAP, 1.0))[0]
    # tanh(8) = 1 - 2.3e-7: psi_alpha is theta to ~1e-6 rad
    assert math.isclose(toward, -math.pi / 4, abs_tol=1e-5)  # toward the reference
    assert math.isclose(literal, 3 * math.pi / 4, abs_tol=1e-5)  # away from it


# --- wrap_angle (NOTES item 4) ----------------------------------------------------------


@given(a=st.floats(-1e4, 1e4))
def test_wrap_angle_range_and_multiple_of_two_pi(a):
    w = ppc.wrap_angle(a)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2 * math.pi)
    # k is an integer up to the rounding of 2 pi k and of a - w (a few ulps of |a|)
    assert abs(k - round(k)) <= 8 * EPS * max(1.0, abs(a))


def test_wrap_angle_boundaries():
    assert ppc.wrap_angle(math.pi) == math.pi
    assert ppc.wrap_angle(-math.pi) == math.pi
    assert ppc.wrap_angle(0.0) == 0.0
    # 3 pi and -3 pi land on +pi up to the rounding of 2 pi k (a few ulps of 3 pi)
    assert math.isclose(ppc.wrap_angle(3 * math.pi), math.pi, abs_tol=4 * EPS * 3 * math.pi)
    assert math.isclose(ppc.wrap_angle(-3 * math.pi), math.pi, abs_tol=4 * EPS * 3 * math.pi)


@example(a=float(np.nextafter(-math.pi, 0.0)))
@given(a=st.floats(-math.pi, math.pi, exclude_min=True))
def test_wrap_angle_is_identity_inside_range(a):
    w = ppc.wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert w == a


# --- Nussbaum function (29) -------------------------------------------------------------


@given(chi=st.floats(-1e3, 1e3))
def test_nussbaum_is_chi_squared_cos_chi(chi):
    # the same formula; numba's and CPython's libm cos may differ by an ulp
    assert math.isclose(ppc.nussbaum(chi), chi * chi * math.cos(chi), rel_tol=8 * EPS, abs_tol=1e-300)


# --- norms of (24) (NOTES item 7) ---------------------------------------------------------

# The closed-form eigenvalue goes through acos(r) with r -> -1 when the two largest
# eigenvalues coincide; acos has infinite slope there, so an O(eps) error in r becomes an
# O(sqrt(eps)) ~ 1.5e-8 relative error in the angle and in the eigenvalue. Measured worst case
# over 2e5 random and degenerate matrices: 2.1e-8 of max |a_ij|. Tolerance: 1e-7.
EIG_RTOL = 1e-7


# Magnitudes below 1e-30 are replaced by 0 to keep the examples in the range phi_1 sees in a
# run; tiny matrices have their own test (test_sym3_max_eig_tiny_matrix).
def _no_tiny(x):
    return 0.0 if abs(x) < 1e-30 else x


entries = st.floats(-1e3, 1e3).map(_no_tiny)


@st.composite
def symmetric_3x3(draw):
    kind = draw(st.sampled_from(["random", "repeated-top", "repeated-bottom", "scalar"]))
    if kind == "random":
        a = [draw(entries) for _ in range(6)]
        return np.array([[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]])
    lam = sorted(draw(st.floats(-100.0, 100.0).map(_no_tiny)) for _ in range(3))
    if kind == "repeated-top":
        lam[1] = lam[2]
    elif kind == "repeated-bottom":
        lam[1] = lam[0]
    else:
        lam = [lam[0]] * 3
    g = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(3)] for _ in range(3)])
    assume(abs(np.linalg.det(g)) > 1e-3)
    Q, _ = np.linalg.qr(g)
    A = Q @ np.diag(lam) @ Q.T
    return 0.5 * (A + A.T)


@given(A=symmetric_3x3())
def test_sym3_max_eig_matches_numpy(A):
    got = ppc._sym3_max_eig(A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2])
    ref = np.linalg.eigvalsh(A).max()
    scale = max(np.abs(A).max(), 1e-300)
    assert abs(got - ref) <= EIG_RTOL * scale


@given(nu=st.tuples(*[st.floats(-10.0, 10.0).map(_no_tiny)] * 3), xd=st.tuples(*[entries] * 3))
@example(nu=(0.0, 0.0, 0.0), xd=(2.0, 2.0, 0.0))  # two equal singular values (acos at -1)
@example(nu=(0.0, 0.0, 0.0), xd=(0.0, 0.0, 0.0))  # phi_1 = 0
def test_phi1_norms_match_numpy(nu, xd):
    u, v, r = nu
    A = np.array([[xd[0], -v * r, 0.0], [u * r, xd[1], 0.0], [-u * v, u * v, xd[2]]])
    spectral = ppc.phi1_norm(u, v, r, *xd, False)
    fro = ppc.phi1_norm(u, v, r, *xd, True)
    ref2 = np.linalg.norm(A, 2)
    # sqrt halves the eigenvalue's relative error (EIG_RTOL) on ||A||^2 = lambda_max(A^T A)
    assert abs(spectral - ref2) <= EIG_RTOL * max(ref2, 1e-300)
    # Frobenius: a sum of 7 squares and a sqrt, a few ulps either way
    assert math.isclose(fro, np.linalg.norm(A, "fro"), rel_tol=8 * EPS, abs_tol=1e-300)


def test_sym3_max_eig_tiny_matrix():
    lam = 3.27e-221
    assert math.isclose(ppc._sym3_max_eig(0.0, 0.0, 0.0, 0.0, 0.0, lam), lam, rel_tol=EIG_RTOL)


@given(nu=st.tuples(*[st.floats(-10.0, 10.0)] * 3), xd=st.tuples(*[st.floats(-1e3, 1e3)] * 3))
def test_bounding_function_is_sum_of_norms_plus_one(nu, xd):
    """phi = ||phi_1|| + ||phi_2|| + ||phi_3|| + 1 (24), phi_2 = diag(nu), phi_3 = diag(nu|nu|)."""
    u, v, r = nu
    A = np.array([[xd[0], -v * r, 0.0], [u * r, xd[1], 0.0], [-u * v, u * v, xd[2]]])
    phi2 = np.diag([u, v, r])
    phi3 = np.diag([u * abs(u), v * abs(v), r * abs(r)])
    for code, order in ((L.NORM_SPECTRAL, 2), (L.NORM_FRO, "fro")):
        p = np.zeros(L.N_PARAM)
        p[L.P_NORM] = code
        got = ppc.bounding_function(np.array(nu), np.array(xd), p)
        ref = np.linalg.norm(A, order) + np.linalg.norm(phi2, order) + np.linalg.norm(phi3, order) + 1.0
        assert abs(got - ref) <= EIG_RTOL * ref  # the phi_1 term dominates the error
