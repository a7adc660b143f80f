"""The plant, eq. (2): nu_dot (J(psi) and C(nu) are tested in test_kinematics.py)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim_core import layout as L
from sim_core import vehicle

EPS = np.finfo(float).eps

speeds = st.floats(-5.0, 5.0, allow_nan=False)


def _paper_plant():
    p = np.zeros(L.N_PARAM)
    # Section 4 (Cui et al.): m11 = 200, m22 = 250, m33 = 80,
    # d11 = 70 + 100|u|, d22 = 100 + 200|v|, d33 = 50 + 100|r|
    p[L.P_M11], p[L.P_M22], p[L.P_M33] = 200.0, 250.0, 80.0
    p[L.P_XU], p[L.P_XUU] = 70.0, 100.0
    p[L.P_YV], p[L.P_YVV] = 100.0, 200.0
    p[L.P_NR], p[L.P_NRR] = 50.0, 100.0
    return p


@given(
    u=speeds,
    v=speeds,
    r=speeds,
    tau_u=st.floats(-1e4, 1e4),
    tau_r=st.floats(-1e4, 1e4),
    d=st.tuples(*[st.floats(-100.0, 100.0)] * 3),
)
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
    assert np.all(np.abs(out[L.U : L.R + 1] - expected) <= 32 * EPS * (scale + 1e-300))
    # only the body-velocity slots are written
    assert np.all(out[: L.U] == 0.0) and np.all(out[L.R + 1 :] == 0.0)
