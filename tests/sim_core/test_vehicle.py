"""The plant, eqs. (1)-(2): rotation J(psi), Coriolis C(nu), and nu_dot."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim_core import layout as L
from sim_core import vehicle

EPS = np.finfo(float).eps

angles = st.floats(-1e3, 1e3, allow_nan=False)
speeds = st.floats(-5.0, 5.0, allow_nan=False)
masses = st.floats(1.0, 1e4, allow_nan=False)


@given(psi=angles)
def test_rotation_is_orthogonal(psi):
    J = vehicle.rotation(psi)
    # entries are cos/sin rounded to 1 ulp; cos^2 + sin^2 then carries a few ulps of 1
    np.testing.assert_allclose(J.T @ J, np.eye(3), rtol=0, atol=8 * EPS)
    # and it is the rotation of eq. (1), not its transpose: the body x axis points along psi
    np.testing.assert_allclose(J @ [1.0, 0.0, 0.0], [np.cos(psi), np.sin(psi), 0.0],
                               rtol=0, atol=4 * EPS)


@given(u=speeds, v=speeds, r=speeds, m11=masses, m22=masses)
def test_coriolis_is_skew_and_does_no_work(u, v, r, m11, m22):
    nu = np.array([u, v, r])
    C = vehicle.coriolis(nu, m11, m22)
    # skew symmetry holds entry by entry, exactly (each entry is a single product)
    assert np.array_equal(C, -C.T)
    # nu^T C nu = 0: the three products cancel analytically; each carries one rounding of
    # at most eps/2 of its magnitude, and the sums add a few more ulps of the largest term
    work = nu @ C @ nu
    scale = (m11 + m22) * abs(u * v * r)
    assert abs(work) <= 16 * EPS * scale


def _paper_plant():
    p = np.zeros(L.N_PARAM)
    # Section 4 (Cui et al.): m11 = 200, m22 = 250, m33 = 80,
    # d11 = 70 + 100|u|, d22 = 100 + 200|v|, d33 = 50 + 100|r|
    p[L.P_M11], p[L.P_M22], p[L.P_M33] = 200.0, 250.0, 80.0
    p[L.P_XU], p[L.P_XUU] = 70.0, 100.0
    p[L.P_YV], p[L.P_YVV] = 100.0, 200.0
    p[L.P_NR], p[L.P_NRR] = 50.0, 100.0
    return p


@given(u=speeds, v=speeds, r=speeds, tau_u=st.floats(-1e4, 1e4), tau_r=st.floats(-1e4, 1e4),
       d=st.tuples(*[st.floats(-100.0, 100.0)] * 3))
def test_body_acceleration_matches_independent_assembly(u, v, r, tau_u, tau_r, d):
    p = _paper_plant()
    nu = np.array([u, v, r])
    out = np.zeros(L.N_STATE)
    vehicle.body_acceleration(nu, tau_u, tau_r, np.array(d), p, out)
    # eq. (2), assembled from the paper's matrices with numpy
    M = np.diag([200.0, 250.0, 80.0])
    C = np.array([[0.0, 0.0, -250.0 * v], [0.0, 0.0, 200.0 * u], [250.0 * v, -200.0 * u, 0.0]])
    D = np.diag([70.0 + 100.0 * abs(u), 100.0 + 200.0 * abs(v), 50.0 + 100.0 * abs(r)])
    tau = np.array([tau_u, 0.0, tau_r])
    expected = np.linalg.solve(M, tau + np.array(d) - C @ nu - D @ nu)
    # different order of the same ~6 roundings per row; scale by the largest force term
    scale = (np.abs(tau) + np.abs(d) + np.abs(C @ nu) + np.abs(D @ nu)) / np.diag(M)
    assert np.all(np.abs(out[L.U:L.R + 1] - expected) <= 32 * EPS * (scale + 1e-300))
    # only the body-velocity slots are written
    assert np.all(out[:L.U] == 0.0) and np.all(out[L.R + 1:] == 0.0)
