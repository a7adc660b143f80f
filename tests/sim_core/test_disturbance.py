"""Disturbances d(t) in the body frame (disturbance.py): eqs. (49)-(50), currents, and the
seeded Gauss-Markov current."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim_core import disturbance as dist
from sim_core import layout as L
from sim_core.compiled import compile_scenario
from sim_core.scenario import Scenario

EPS = np.finfo(float).eps


def f49(t):
    """Eq. (49), typed from the paper (earth-frame force, N and N m)."""
    return np.array(
        [
            10 + 1.8 * np.sin(0.7 * t) + 1.2 * np.sin(0.05 * t) + 1.2 * np.sin(0.9 * t),
            5 + 0.4 * np.sin(0.1 * t) + 0.2 * np.cos(0.6 * t),
            0.0,
        ]
    )


def f50(t):
    """Eq. (50), typed from the paper."""
    return np.array(
        [
            14 + np.sin(0.8 * t + np.pi / 8) - 0.5 * np.sin(0.5 * np.pi * t),
            8 + 1.2 * np.sin(0.8 * t + np.pi / 8) + 0.6 * np.sin(0.6 * np.pi * t),
            3 + np.sin(0.8 * t + np.pi / 6) - 0.5 * np.sin(0.3 * np.pi * t),
        ]
    )


def J(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _plant_p():
    p, _ = compile_scenario(Scenario())  # the Section 4 vehicle
    return p


times = st.floats(0.0, 600.0)
angles = st.floats(-20.0, 20.0)
body_velocities = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-2.0, 2.0))


@given(t=times, psi=angles, nu=body_velocities, scale=st.floats(0.0, 10.0))
def test_paper_disturbances_are_rotated_forces(t, psi, nu, scale):
    p = _plant_p()
    tab = np.zeros(1)
    for kind, f in ((L.DIST_PAPER49, f49), (L.DIST_PAPER50, f50)):
        p[L.P_DIST_KIND] = kind
        p[L.P_DIST] = scale
        d = np.array(dist.body_disturbance(t, psi, np.array(nu), p, tab))
        expected = scale * (J(psi).T @ f(t))
        # |f| <= 17 N and the sums of ~5 sines round to a few ulps of that; numpy's and
        # libm's sin may differ by an ulp each: 1e-13 * (1 + scale) absolute
        np.testing.assert_allclose(d, expected, rtol=0, atol=1e-13 * (1 + scale) * 17)


def test_paper_disturbance_is_not_symmetric_in_the_rotation():
    """Guard: J^T f and J f differ, so the property above can tell the frames apart."""
    p = _plant_p()
    p[L.P_DIST_KIND], p[L.P_DIST] = L.DIST_PAPER49, 1.0
    d = np.array(dist.body_disturbance(3.0, 1.0, np.zeros(3), p, np.zeros(1)))
    assert np.abs(d - J(1.0) @ f49(3.0)).max() > 1.0


@given(psi=angles, nu=body_velocities, direction=st.floats(-2 * math.pi, 2 * math.pi))
def test_current_of_speed_zero_gives_no_force(psi, nu, direction):
    p = _plant_p()
    p[L.P_DIST_KIND] = L.DIST_CURRENT
    p[L.P_DIST], p[L.P_DIST + 1] = 0.0, direction
    # nu_r = nu - J^T [0, 0, 0] = nu exactly, so D(nu) nu - D(nu_r) nu_r is exactly 0
    assert dist.body_disturbance(5.0, psi, np.array(nu), p, np.zeros(1)) == (0.0, 0.0, 0.0)


@given(psi=angles, speed=st.floats(0.0, 3.0), direction=st.floats(-2 * math.pi, 2 * math.pi))
def test_vehicle_drifting_with_the_current_feels_only_its_own_damping(psi, speed, direction):
    """nu = current in the body frame (r = 0): relative velocity 0, so d = D(nu) nu."""
    p = _plant_p()
    p[L.P_DIST_KIND] = L.DIST_CURRENT
    p[L.P_DIST], p[L.P_DIST + 1] = speed, direction
    vc_earth = np.array([speed * math.cos(direction), speed * math.sin(direction), 0.0])
    nu = J(psi).T @ vc_earth
    d = np.array(dist.body_disturbance(5.0, psi, nu, p, np.zeros(1)))
    u, v = nu[0], nu[1]
    D_nu_nu = np.array([(70.0 + 100.0 * abs(u)) * u, (100.0 + 200.0 * abs(v)) * v, 0.0])
    # the relative velocity is zero up to the rounding of J^T v_c (~eps * speed), which the
    # damping (<= ~700 kg/s) turns into <= ~1e-12 N; the force itself is up to ~2e3 N
    np.testing.assert_allclose(d, D_nu_nu, rtol=1e-12, atol=1e-11)


def test_current_pushes_a_vehicle_at_rest_downstream():
    p = _plant_p()
    p[L.P_DIST_KIND] = L.DIST_CURRENT
    p[L.P_DIST], p[L.P_DIST + 1] = 0.5, 0.0  # 0.5 m/s along earth x; vehicle heading x
    d = dist.body_disturbance(0.0, 0.0, np.zeros(3), p, np.zeros(1))
    # d = -D(nu_r) nu_r with nu_r = (-0.5, 0, 0): (70 + 100 * 0.5) * 0.5 = 60 N forward
    assert d == (60.0, 0.0, 0.0)


# --- the Gauss-Markov current -------------------------------------------------------------


def test_gauss_markov_table_is_deterministic_per_seed():
    kw = dict(duration_s=200.0, mean=(0.1, -0.2), sigma=0.05, time_constant_s=5.0)
    a = dist.gauss_markov_table(seed=7, **kw)
    b = dist.gauss_markov_table(seed=7, **kw)
    c = dist.gauss_markov_table(seed=8, **kw)
    assert np.array_equal(a, b)
    assert a.shape == c.shape and not np.array_equal(a, c)
    # header: [n, dt], then n (vx, vy) pairs starting at the mean
    n, dt = int(a[0]), a[1]
    assert dt == 0.1 and len(a) == 2 + 2 * n and n * dt >= 200.0
    assert (a[2], a[3]) == (0.1, -0.2)


def test_gauss_markov_statistics():
    """Long table: mean, stationary std sigma and lag-1 correlation exp(-dt/T) per axis."""
    sigma, T, dt = 0.05, 1.0, 0.1
    mean = (0.3, -0.1)
    tab = dist.gauss_markov_table(20_000.0, mean, sigma, T, seed=123, sample_dt_s=dt)
    v = tab[2:].reshape(-1, 2)
    N = len(v)
    a = math.exp(-dt / T)
    # AR(1) with coefficient a: the sample variance has relative std
    # sqrt(2 (1 + a^2) / ((1 - a^2) N)) = 0.010 for N = 2e5, so the sample std has 0.005;
    # the sample mean has std sigma sqrt((1 + a) / ((1 - a) N)) = 0.010 sigma; the lag-1
    # correlation has std ~ sqrt((1 - a^2) / N) = 0.001. Tolerances are 5 of those stds (the
    # table is seeded, so this is deterministic; 5 std would be exceeded by chance < 1e-6)
    rel_std_sd = math.sqrt(2 * (1 + a * a) / ((1 - a * a) * N)) / 2
    mean_sd = sigma * math.sqrt((1 + a) / ((1 - a) * N))
    corr_sd = math.sqrt((1 - a * a) / N)
    for axis in range(2):
        x = v[:, axis]
        assert abs(x.std() / sigma - 1.0) < 5 * rel_std_sd
        assert abs(x.mean() - mean[axis]) < 5 * mean_sd
        xc = x - x.mean()
        rho1 = float(np.dot(xc[1:], xc[:-1]) / np.dot(xc, xc))
        assert abs(rho1 - a) < 5 * corr_sd


def test_gauss_markov_current_is_interpolated_from_the_table():
    sc = Scenario(duration=50.0, disturbance={"kind": "gauss-markov", "seed": 4, "sigma": 0.2})
    p, tab = compile_scenario(sc)
    off = int(p[L.P_TAB_DIST])
    samples = tab[off + 2 : off + 2 + 2 * int(tab[off])].reshape(-1, 2)
    for k in (0, 1, 17, 250):
        vx, vy = dist.gauss_markov_velocity(k * 0.1, tab, off)
        # t / dt may round to k - 1 + (1 - ulp): interpolation weight off by ~1e-15
        np.testing.assert_allclose((vx, vy), samples[k], rtol=0, atol=1e-14)
    vx, vy = dist.gauss_markov_velocity(1.75, tab, off)  # halfway between samples 17 and 18
    # 1.75 / 0.1 = 17.5 up to an ulp: the weights are 1/2 to ~1e-15
    np.testing.assert_allclose((vx, vy), 0.5 * (samples[17] + samples[18]), rtol=0, atol=1e-14)
