"""Desired trajectories (reference.py): analytic derivatives and the desired heading."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from sim_core import layout as L
from sim_core import reference
from sim_core.compiled import compile_scenario
from sim_core.scenario import Scenario

from ._numdiff import d1, d1_angle, d2

WAYPOINTS = [(0.0, 0.0), (20.0, 10.0), (40.0, 0.0), (55.0, -12.0), (60.0, 10.0)]

REFERENCES = {
    "paper": {"kind": "paper"},
    "paper-los": {"kind": "paper", "heading": "los"},
    "circle": {"kind": "circle", "center": (3.0, -4.0), "radius": 20.0, "angular_rate": 0.05},
    "circle-los": {"kind": "circle", "radius": 20.0, "angular_rate": 0.05, "heading": "los"},
    "figure-eight": {"kind": "figure-eight", "angular_rate": 0.05},
    "line": {"kind": "line", "start": (1.0, 2.0), "speed": 0.7, "course": 2.0},
    "waypoints": {"kind": "waypoints", "points": WAYPOINTS, "speed": 0.8},
}


def _compiled(ref):
    # the default start (-2, 2) is outside the funnel around some of these references, which
    # the Scenario refuses; only the reference's slots are read here
    return compile_scenario(Scenario.from_record({"reference": ref, "disturbance": {"kind": "none"}}))


def _knots(tab, p):
    off = int(p[L.P_TAB_REF])
    n = int(tab[off])
    return tab[off + 1 : off + 2 + n]


def _compiled_away_from_knots(name, t):
    """The compiled reference; for the spline, only ``t`` at least 0.1 s from a knot: it is
    C2 with jumps in the third derivative there, so the stencils [t - 2h, t + 2h] of the
    finite differences must stay inside one piece."""
    p, tab = _compiled(REFERENCES[name])
    if name == "waypoints":
        assume(np.min(np.abs(_knots(tab, p) - t)) > 0.1)
    return p, tab


@pytest.mark.parametrize("name", sorted(REFERENCES))
@given(t=st.floats(0.5, 300.0))
def test_position_derivatives_match_finite_differences(name, t):
    p, tab = _compiled_away_from_knots(name, t)

    def pos(s):
        return reference.position_reference(s, p, tab)[:2]

    xd, yd, dxd, dyd, ddxd, ddyd = reference.position_reference(t, p, tab)
    # first derivative: 5-point stencil, h = 1e-3: truncation h^4 |f^(5)| / 30 and rounding
    # ~ eps |f| / h ~ 1e-11 for |f| <= ~200 m; 1e-8 m/s is well above both
    np.testing.assert_allclose([dxd, dyd], d1(pos, t, 1e-3), rtol=0, atol=1e-8)
    # second derivative: h = 1e-2, rounding ~ 16 eps |f| / h^2 ~ 1e-9; truncation
    # h^4 |f^(6)| / 90 negligible (rates <= 0.1 rad/s); 1e-7 m/s^2
    np.testing.assert_allclose([ddxd, ddyd], d2(pos, t, 1e-2), rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", sorted(REFERENCES))
@given(t=st.floats(0.5, 300.0))
def test_heading_rate_matches_finite_difference(name, t):
    p, tab = _compiled_away_from_knots(name, t)

    def psi_d(s):
        return reference.desired_heading(*reference.position_reference(s, p, tab), p)[0]

    _, rate = reference.desired_heading(*reference.position_reference(t, p, tab), p)
    # atan2 jumps by 2 pi where the heading crosses +-pi: differences are wrapped
    fd = float(d1_angle(psi_d, t, 1e-3))
    # psi_d is O(1) rad with rates <= ~0.3 rad/s: same error budget as the positions
    assert abs(rate - fd) <= 1e-8


def test_headings_are_what_the_options_say():
    for heading in ("tangent", "los"):
        p, tab = _compiled({"kind": "paper", "heading": heading})
        t = 40.0
        xd, yd, dxd, dyd, ddxd, ddyd = reference.position_reference(t, p, tab)
        psi = reference.desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)[0]
        expected = math.atan2(dyd, dxd) if heading == "tangent" else math.atan2(yd, xd)
        assert psi == expected
    # and they differ (y_d/x_d is not the path slope on (48)): at t = 125 s (w t = pi/2) the
    # tangent is level and the line of sight is atan(10 / 62.5) = 0.159 rad
    p_t, _ = _compiled({"kind": "paper"})
    p_l, _ = _compiled({"kind": "paper", "heading": "los"})
    args = reference.position_reference(125.0, p_t, np.zeros(1))
    # cos(w t) at w t = pi/2 is ~1e-16, not 0; atan2 of the rounded y_d / x_d: a few ulps
    assert abs(reference.desired_heading(*args, p_t)[0]) < 1e-12
    assert math.isclose(reference.desired_heading(*args, p_l)[0], math.atan(10.0 / 62.5), rel_tol=1e-12)


def test_los_heading_limit_at_origin():
    """NOTES item 1: atan2(y_d, x_d) is 0/0 at t = 0 on (48); use its limit.

    The limit along x_d = 0.5 t, y_d = 10 sin(0.004 pi t) is atan(10 * 0.004 pi / 0.5) =
    atan(0.2513) = 0.24623 rad. NOTES prints 0.2456, which is 6.7e-4 rad off that value (a
    typo in NOTES, by this derivation); the test holds the code to the derived value.
    """
    p, tab = _compiled({"kind": "paper", "heading": "los"})
    xd, yd, dxd, dyd, ddxd, ddyd = reference.position_reference(0.0, p, tab)
    assert xd == 0.0 and yd == 0.0
    psi0, rate0 = reference.desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)
    assert psi0 == math.atan2(dyd, dxd)
    assert math.isclose(psi0, math.atan(10.0 * 0.004 * math.pi / 0.5), rel_tol=1e-14)
    assert abs(psi0 - 0.2456) < 1e-3  # NOTES' figure, to its apparent precision
    assert math.isfinite(rate0)
    # the limit is the value just after the start: continuous at t = 0 (the angle changes
    # by ~rate * t and the atan2 of tiny numbers is accurate to ulps)
    for t in (1e-6, 1e-4):
        psi_t = reference.desired_heading(*reference.position_reference(t, p, tab), p)[0]
        assert abs(psi_t - psi0) <= 1e-3 * t + 1e-12
    # and its rate is the one-sided limit of the finite difference
    fd = (reference.desired_heading(*reference.position_reference(1e-4, p, tab), p)[0] - psi0) / 1e-4
    assert abs(rate0 - fd) <= 1e-6  # first-order difference: error ~ h |psi''| ~ 1e-4 * 1e-3


def test_waypoint_spline_passes_through_waypoints():
    p, tab = _compiled(REFERENCES["waypoints"])
    knots = _knots(tab, p)
    assert len(knots) == len(WAYPOINTS)
    for tk, (wx, wy) in zip(knots, WAYPOINTS):
        xd, yd, *_ = reference.position_reference(tk, p, tab)
        # a cubic evaluated at the end of its piece, h ~ 30 s: a few ulps of ~1e5-size terms
        assert math.isclose(xd, wx, abs_tol=1e-9) and math.isclose(yd, wy, abs_tol=1e-9)
    # knot times follow the chord lengths at the requested speed (cumulative sums: ulps)
    chords = np.hypot(*np.diff(np.array(WAYPOINTS), axis=0).T)
    np.testing.assert_allclose(np.diff(knots), chords / 0.8, rtol=1e-12)


def test_waypoint_reference_continues_straight_after_the_last_knot():
    p, tab = _compiled(REFERENCES["waypoints"])
    t_end = _knots(tab, p)[-1]
    x0, y0, vx, vy, ax, ay = reference.position_reference(t_end, p, tab)
    x1, y1, vx1, vy1, ax1, ay1 = reference.position_reference(t_end + 10.0, p, tab)
    assert (ax, ay, ax1, ay1) == (0.0, 0.0, 0.0, 0.0)
    assert (vx1, vy1) == (vx, vy)
    # x0 + 10 vx with |x| ~ 60 m: a few ulps of 60
    assert math.isclose(x1, x0 + 10.0 * vx, abs_tol=1e-9)
    assert math.isclose(y1, y0 + 10.0 * vy, abs_tol=1e-9)
    # continuity of position and velocity at the last knot (natural spline: zero curvature);
    # 1e-9 s before it they differ by ~1e-9 |v| and ~1e-9 |a|, below 1e-8
    xm, ym, vxm, vym, *_ = reference.position_reference(t_end - 1e-9, p, tab)
    assert math.isclose(xm, x0, abs_tol=1e-8) and math.isclose(vxm, vx, abs_tol=1e-8)
