"""Kinematics (kinematics.py): J(psi) of eq. (1), dJ/dt, and C(nu) of eq. (2).

These are the functions the simulation calls (closed_loop, ppc, com, disturbance, vehicle),
so their properties are tested on exactly those functions.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim_core import kinematics as K

from ._numdiff import d1

EPS = np.finfo(float).eps

angles = st.floats(-1e3, 1e3, allow_nan=False)
# speeds away from the underflow range: a product that falls into the subnormals is rounded
# absolutely, not to an ulp of itself, and no bound in ulps holds (hypothesis found
# v = 5e-324 breaking the no-work bound). 1e-100 keeps every triple product of speeds and
# masses normal; 0 itself stays in.
speeds = st.floats(-5.0, 5.0, allow_nan=False).filter(lambda x: x == 0.0 or abs(x) >= 1e-100)
masses = st.floats(1.0, 1e4, allow_nan=False)


def _mat(rows):
    return np.array(rows, dtype=float)


def _matvec(A, x):
    """A x summed left to right in Python floats (numpy's matmul may fuse multiply-adds)."""
    return np.array([sum(float(A[i][k]) * float(x[k]) for k in range(3)) for i in range(3)])


@given(psi=angles)
def test_rotation_is_orthogonal(psi):
    J = _mat(K.rotation(psi))
    # entries are cos/sin rounded to 1 ulp; cos^2 + sin^2 then carries a few ulps of 1
    np.testing.assert_allclose(J.T @ J, np.eye(3), rtol=0, atol=8 * EPS)
    # and it is the rotation of eq. (1), not its transpose: the body x axis points along psi
    np.testing.assert_allclose(J @ [1.0, 0.0, 0.0], [np.cos(psi), np.sin(psi), 0.0], rtol=0, atol=4 * EPS)


@given(psi=angles, u=speeds, v=speeds, r=speeds)
def test_earth_from_body_and_back_are_J_and_its_transpose(psi, u, v, r):
    J = _mat(K.rotation(psi))
    nu = np.array([u, v, r])
    # the same products and sums as the matrix product, whose extra terms are exact zeros:
    # equal to the last bit
    assert np.array_equal(K.earth_from_body(psi, u, v, r), _matvec(J, nu))
    assert np.array_equal(K.body_from_earth(psi, u, v, r), _matvec(J.T, nu))
    # J^T J = I through the two functions: each rotation rounds the 2 entries it sums (an
    # ulp of |nu| each) and carries the few ulps of cos^2 + sin^2 - 1 (see above)
    back = K.body_from_earth(psi, *K.earth_from_body(psi, u, v, r))
    np.testing.assert_allclose(back, nu, rtol=0, atol=16 * EPS * (abs(u) + abs(v)))


@given(psi=st.floats(-math.pi, math.pi), r=st.floats(1e-3, 5.0), sign=st.sampled_from([-1, 1]))
def test_rotation_rate_is_the_time_derivative_of_J(psi, r, sign):
    """dJ/dt = r S J(psi) against a 5-point central difference of J(psi + r t) at t = 0."""
    r *= sign
    h = 1e-3 / abs(r)  # a step of 1e-3 rad in psi
    fd = d1(lambda t: _mat(K.rotation(psi + r * t)), 0.0, h)
    # truncation (r h)^4 |r| / 30 = 3e-14 |r|; rounding: each J entry is off by ~1 ulp of
    # cos/sin plus the rounding of the angle psi + r t (|psi| <= pi: 4.4e-16), i.e. ~6e-16,
    # times the stencil's 18 / 12 over h: 9e-16 / h = 9e-13 |r|. A decade of margin.
    np.testing.assert_allclose(_mat(K.rotation_rate(psi, r)), fd, rtol=0, atol=1e-11 * abs(r))
    # and J^T dJ/dt = r S is skew (exactly zero on its diagonal up to rounding of c s - s c)
    W = _mat(K.rotation(psi)).T @ _mat(K.rotation_rate(psi, r))
    np.testing.assert_allclose(
        W, [[0.0, -r, 0.0], [r, 0.0, 0.0], [0.0, 0.0, 0.0]], rtol=0, atol=8 * EPS * abs(r)
    )


@given(u=speeds, v=speeds, r=speeds, m11=masses, m22=masses)
def test_coriolis_is_skew_and_does_no_work(u, v, r, m11, m22):
    nu = np.array([u, v, r])
    C = _mat(K.coriolis(nu, m11, m22))
    # skew symmetry holds entry by entry, exactly (each entry is a single product)
    assert np.array_equal(C, -C.T)
    # nu^T C nu = 0: the three products cancel analytically; each carries one rounding of
    # at most eps/2 of its magnitude, and the sums add a few more ulps of the largest term
    work = nu @ C @ nu
    scale = (m11 + m22) * abs(u * v * r)
    assert abs(work) <= 16 * EPS * scale
    # the product the simulation uses (vehicle.body_acceleration) is C(nu) nu ...
    force = np.array(K.coriolis_force(nu, m11, m22))
    # ... entry by entry: the first two are the same two products (exact up to the zeros of
    # C); the third is factored, (m22 - m11) u v against m22 v u - m11 u v: a few roundings
    # of the larger of m22 |u v| and m11 |u v|
    product = _matvec(C, nu)
    assert np.array_equal(force[:2], product[:2])
    assert abs(force[2] - product[2]) <= 8 * EPS * (m11 + m22) * abs(u * v)
    # ... and it does no work either (same reasoning as for the matrix)
    assert abs(nu @ force) <= 16 * EPS * scale
