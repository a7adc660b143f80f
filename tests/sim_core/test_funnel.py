"""The funnel (7)-(8) and the error map (14)-(15)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from sim_core import funnel
from sim_core import layout as L

from ._numdiff import d1

widths = st.floats(0.01, 10.0)


@st.composite
def funnel_axis(draw):
    """(ebar0, ebar_inf, elow0, elow_inf, mu) with 0 < *_inf <= *_0, as Scenario allows."""
    ebar0 = draw(st.floats(0.02, 5.0))
    elow0 = draw(st.floats(0.02, 5.0))
    ebar_inf = draw(st.floats(0.01, 1.0)) * ebar0
    elow_inf = draw(st.floats(0.01, 1.0)) * elow0
    mu = draw(st.floats(0.0, 2.0))
    return ebar0, ebar_inf, elow0, elow_inf, mu


def _p_with(axis, j=1):
    p = np.zeros(L.N_PARAM)
    q = L.P_FUNNEL + 5 * j
    p[q : q + 5] = axis
    return p


@given(ebar=widths, elow=widths)
def test_error_map_is_zero_at_zero(ebar, elow):
    assert funnel.error_map(0.0, ebar, elow) == 0.0


@given(ebar=widths, elow=widths, a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_error_map_strictly_increasing_inside(ebar, elow, a, b):
    # two points inside (-elow, ebar), strictly ordered
    e1 = -elow + (ebar + elow) * min(a, b)
    e2 = -elow + (ebar + elow) * max(a, b)
    assume(-elow < e1 and e2 < ebar)
    # neighbouring floats can map to the same rounded z1; ask for a gap well above the
    # resolution of e (1e-9 of the funnel width is ~1e7 ulps)
    assume(e2 - e1 > 1e-9 * (ebar + elow))
    assert funnel.error_map(e1, ebar, elow) < funnel.error_map(e2, ebar, elow)
    # the derivative (15) is positive everywhere inside, which is what makes it strict
    P, _ = funnel.error_map_jacobian(e1, ebar, elow, 0.0, 0.0)
    assert P > 0.0


@given(
    ebar=widths,
    elow=widths,
    a=st.floats(1e-6, 1.0 - 1e-6),
    ebar_dot=st.floats(-1.0, 1.0),
    elow_dot=st.floats(-1.0, 1.0),
)
def test_P_positive_inside(ebar, elow, a, ebar_dot, elow_dot):
    e = -elow + (ebar + elow) * a
    assume(-elow < e < ebar)
    P, Q = funnel.error_map_jacobian(e, ebar, elow, ebar_dot, elow_dot)
    assert P > 0.0 and math.isfinite(Q)


@given(axis=funnel_axis(), t=st.floats(0.0, 30.0), j=st.integers(0, 2))
def test_bounds_derivatives_match_finite_differences(axis, t, j):
    p = _p_with(axis, j)
    ebar0, ebar_inf, elow0, elow_inf, mu = axis
    eb, el, deb, delo = funnel.bounds(t, p, j)
    # the values are eqs. (7)-(8) as printed (same formula: exp and two products, a few ulps)
    assert math.isclose(eb, (ebar0 - ebar_inf) * math.exp(-mu * t) + ebar_inf, rel_tol=1e-14)
    assert math.isclose(el, (elow0 - elow_inf) * math.exp(-mu * t) + elow_inf, rel_tol=1e-14)
    h = 1e-3
    fd = d1(lambda s: funnel.bounds(s, p, j)[:2], t, h)
    # 5-point stencil: truncation h^4 mu^5 |A| / 30 < 1e-12 * 5 * 32 / 30 for mu <= 2;
    # rounding ~ eps * 5 / h ~ 1e-12: 1e-9 is far above both and far below |mu A| ~ 1e-2..10
    np.testing.assert_allclose([deb, delo], fd, rtol=0, atol=1e-9)


@given(
    axis=funnel_axis(),
    t=st.floats(0.0, 20.0),
    w=st.floats(0.1, 3.0),
    phase=st.floats(0.0, 2 * math.pi),
    amp=st.floats(0.0, 0.45),
)
def test_P_and_Q_give_the_rate_of_z1(axis, t, w, phase, amp):
    """dz1/dt = P de/dt + Q along a smooth e(t) that stays inside the funnel (15)."""
    p = _p_with(axis)

    def e_of(s):
        # e(s) = -elow(s) + (ebar(s) + elow(s)) sigma(s), sigma in [0.05, 0.95]: inside
        eb, el, _, _ = funnel.bounds(s, p, 1)
        sigma = 0.5 + amp * math.sin(w * s + phase)
        return -el + (eb + el) * sigma

    def z1_of(s):
        eb, el, _, _ = funnel.bounds(s, p, 1)
        return funnel.error_map(e_of(s), eb, el)

    h = 1e-4
    eb, el, deb, delo = funnel.bounds(t, p, 1)
    e = e_of(t)
    de = float(d1(e_of, t, h))  # de/dt by finite differences, independent of (15)
    P, Q = funnel.error_map_jacobian(e, eb, el, deb, delo)
    dz1 = float(d1(z1_of, t, h))
    # stencil rounding ~ eps |z1| / h and truncation ~ h^4 |z1^(5)|; |z1| <= ~1/(0.05 w_min)
    # with w_min ~ 2e-4 here, so both stay below 1e-6 of the rate scale |P de| + |Q| + 1
    scale = abs(P * de) + abs(Q) + 1.0
    assert abs(dz1 - (P * de + Q)) <= 1e-6 * scale
    # and Q is not trivially zero when the funnel moves: the test can tell a wrong Q
    if abs(deb) + abs(delo) > 1e-3 and abs(e) > 1e-3:
        assert Q != 0.0


def test_printed_Q_would_fail():
    """Guard that the FD test above can fail: the garbled printed Q of (15) does not fit."""
    p = _p_with((1.0, 0.1, 3.0, 0.1, 0.1))
    t, e, de = 2.0, 0.3, 0.2
    eb, el, deb, delo = funnel.bounds(t, p, 1)
    P, Q = funnel.error_map_jacobian(e, eb, el, deb, delo)
    # the printed Q: (-e^2 (ebar - e_dot) - e (ebar elow + ebar elow_dot)) / D^2
    D2 = ((eb - e) * (e + el)) ** 2
    Q_printed = (-e * e * (eb - de) - e * (eb * el + eb * delo)) / D2

    def z1_at(s):
        ebs, els, _, _ = funnel.bounds(s, p, 1)
        return funnel.error_map(e + de * (s - t), ebs, els)

    dz1 = float(d1(z1_at, t, 1e-4))
    # ours agrees to the FD error budget of the property test above (1e-6 of the scale; here
    # well inside 1e-8); the printed one misses by more than a percent of the rate
    assert abs(dz1 - (P * de + Q)) < 1e-8 * abs(dz1)
    assert abs(dz1 - (P * de + Q_printed)) > 1e-2 * abs(dz1)
