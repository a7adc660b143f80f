"""Desired trajectories eta_d(t) with analytic first and second derivatives.

Every kind returns ``(x_d, y_d, dx_d, dy_d, ddx_d, ddy_d)`` (m, m/s, m/s^2). The desired
heading psi_d and its rate follow from them by :func:`desired_heading` (NOTES item 1).

Reference parameters ``p[P_REF:P_REF + N_REF]`` by kind (their slots are named in
:mod:`sim_core.layout`: ``P_PAPER_*``, ``P_CIRCLE_*``, ``P_EIGHT_*``, ``P_LINE_*``):

=============  =====================================================================
kind           parameters, in slot order
=============  =====================================================================
paper (48)     speed a (m/s), amplitude A (m), angular rate w (rad/s):
               x_d = a t, y_d = A sin(w t)
circle         centre cx, cy (m), radius R (m), angular rate w (rad/s), phase (rad):
               x_d = cx + R cos(w t + phase) , y_d = cy + R sin(w t + phase)
figure-eight   centre cx, cy (m), half-widths Ax, Ay (m), angular rate w (rad/s):
               x_d = cx + Ax sin(w t), y_d = cy + Ay sin(2 w t)
line           start x0, y0 (m), speed U (m/s), course chi (rad)
waypoints      a cubic spline x_d(t), y_d(t) through waypoints, stored in ``tab``;
               past its last knot it continues as a straight line at the end velocity
=============  =====================================================================
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from sim_core._jit import jit
from sim_core._types import FloatArray
from sim_core.layout import (
    HEADING_LOS,
    P_CIRCLE_CX,
    P_CIRCLE_CY,
    P_CIRCLE_PHASE,
    P_CIRCLE_RADIUS,
    P_CIRCLE_RATE,
    P_EIGHT_AX,
    P_EIGHT_AY,
    P_EIGHT_CX,
    P_EIGHT_CY,
    P_EIGHT_RATE,
    P_HEADING,
    P_LINE_COURSE,
    P_LINE_SPEED,
    P_LINE_X0,
    P_LINE_Y0,
    P_PAPER_AMPLITUDE,
    P_PAPER_RATE,
    P_PAPER_SPEED,
    P_REF_KIND,
    P_TAB_REF,
    REF_CIRCLE,
    REF_FIGURE8,
    REF_LINE,
    REF_PAPER,
    REF_WAYPOINTS,
)

#: (x_d, y_d, dx_d, dy_d, ddx_d, ddy_d): a reference point and its first two derivatives
Trajectory = tuple[float, float, float, float, float, float]


@jit
def _spline(t: float, tab: FloatArray, off: int) -> Trajectory:
    """Piecewise cubic x(t), y(t) from the table at ``off``: n, knots[n+1], cx[4n], cy[4n]."""
    n = int(tab[off])
    knots = off + 1
    cx = knots + n + 1
    cy = cx + 4 * n
    t_end = tab[knots + n]
    if t >= t_end:
        # straight continuation with the end velocity of the last segment
        k = n - 1
        h = t_end - tab[knots + k]
        a3, a2, a1, a0 = tab[cx + 4 * k], tab[cx + 4 * k + 1], tab[cx + 4 * k + 2], tab[cx + 4 * k + 3]
        b3, b2, b1, b0 = tab[cy + 4 * k], tab[cy + 4 * k + 1], tab[cy + 4 * k + 2], tab[cy + 4 * k + 3]
        xe = ((a3 * h + a2) * h + a1) * h + a0
        ye = ((b3 * h + b2) * h + b1) * h + b0
        vx = (3.0 * a3 * h + 2.0 * a2) * h + a1
        vy = (3.0 * b3 * h + 2.0 * b2) * h + b1
        dt = t - t_end
        return xe + vx * dt, ye + vy * dt, vx, vy, 0.0, 0.0
    # segment by bisection
    lo, hi = 0, n - 1
    if t <= tab[knots]:
        k = 0
    else:
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if tab[knots + mid] <= t:
                lo = mid
            else:
                hi = mid - 1
        k = lo
    h = t - tab[knots + k]
    a3, a2, a1, a0 = tab[cx + 4 * k], tab[cx + 4 * k + 1], tab[cx + 4 * k + 2], tab[cx + 4 * k + 3]
    b3, b2, b1, b0 = tab[cy + 4 * k], tab[cy + 4 * k + 1], tab[cy + 4 * k + 2], tab[cy + 4 * k + 3]
    return (
        ((a3 * h + a2) * h + a1) * h + a0,
        ((b3 * h + b2) * h + b1) * h + b0,
        (3.0 * a3 * h + 2.0 * a2) * h + a1,
        (3.0 * b3 * h + 2.0 * b2) * h + b1,
        6.0 * a3 * h + 2.0 * a2,
        6.0 * b3 * h + 2.0 * b2,
    )


@jit
def position_reference(t: float, p: FloatArray, tab: FloatArray) -> Trajectory:
    """(x_d, y_d) and their first two time derivatives at time t (s)."""
    kind = int(p[P_REF_KIND])
    if kind == REF_PAPER:
        a, amp, w = p[P_PAPER_SPEED], p[P_PAPER_AMPLITUDE], p[P_PAPER_RATE]
        s, c = math.sin(w * t), math.cos(w * t)
        return a * t, amp * s, a, amp * w * c, 0.0, -amp * w * w * s
    if kind == REF_CIRCLE:
        cx, cy, rad = p[P_CIRCLE_CX], p[P_CIRCLE_CY], p[P_CIRCLE_RADIUS]
        w, ph = p[P_CIRCLE_RATE], p[P_CIRCLE_PHASE]
        s, c = math.sin(w * t + ph), math.cos(w * t + ph)
        return (cx + rad * c, cy + rad * s, -rad * w * s, rad * w * c, -rad * w * w * c, -rad * w * w * s)
    if kind == REF_FIGURE8:
        cx, cy, ax, ay = p[P_EIGHT_CX], p[P_EIGHT_CY], p[P_EIGHT_AX], p[P_EIGHT_AY]
        w = p[P_EIGHT_RATE]
        s1, c1 = math.sin(w * t), math.cos(w * t)
        s2, c2 = math.sin(2.0 * w * t), math.cos(2.0 * w * t)
        return (
            cx + ax * s1,
            cy + ay * s2,
            ax * w * c1,
            2.0 * ay * w * c2,
            -ax * w * w * s1,
            -4.0 * ay * w * w * s2,
        )
    if kind == REF_LINE:
        x0, y0 = p[P_LINE_X0], p[P_LINE_Y0]
        speed, course = p[P_LINE_SPEED], p[P_LINE_COURSE]
        vx, vy = speed * math.cos(course), speed * math.sin(course)
        return x0 + vx * t, y0 + vy * t, vx, vy, 0.0, 0.0
    if kind == REF_WAYPOINTS:
        return _spline(t, tab, int(p[P_TAB_REF]))
    return math.nan, math.nan, math.nan, math.nan, math.nan, math.nan


@jit
def desired_heading(
    xd: float, yd: float, dxd: float, dyd: float, ddxd: float, ddyd: float, p: FloatArray
) -> tuple[float, float]:
    """psi_d and d psi_d/dt (rad, rad/s), NOTES item 1.

    ``tangent`` (default): psi_d = atan2(dy_d, dx_d), the heading that needs no steady sway.
    ``los``: the literal atan2(y_d, x_d) of (48); at the origin it takes its limit along the
    path (the direction of the velocity, and half the tangent's turn rate).
    """
    v2 = dxd * dxd + dyd * dyd
    cross = dxd * ddyd - dyd * ddxd
    if int(p[P_HEADING]) == HEADING_LOS:
        r2 = xd * xd + yd * yd
        if r2 > 1e-18:
            return math.atan2(yd, xd), (xd * dyd - yd * dxd) / r2
        if v2 > 0.0:
            return math.atan2(dyd, dxd), 0.5 * cross / v2
        return 0.0, 0.0
    if v2 > 0.0:
        return math.atan2(dyd, dxd), cross / v2
    return 0.0, 0.0


def waypoint_table(waypoints: npt.ArrayLike, speed: float) -> FloatArray:
    """Cubic-spline table for :func:`_spline` through ``waypoints`` (k x 2, m) at ``speed`` (m/s).

    Knot times follow the chord lengths, so the reference moves at roughly ``speed``.
    """
    from scipy.interpolate import CubicSpline

    pts = np.asarray(waypoints, dtype=float)
    chords = np.hypot(*np.diff(pts, axis=0).T)
    knots = np.concatenate([[0.0], np.cumsum(chords) / speed])
    sx = CubicSpline(knots, pts[:, 0], bc_type="natural")
    sy = CubicSpline(knots, pts[:, 1], bc_type="natural")
    n = len(knots) - 1
    # scipy stores c[power descending, segment]
    return np.concatenate([[n], knots, sx.c.T.ravel(), sy.c.T.ravel()])
