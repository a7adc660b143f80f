"""The scene's maths (no viser imports): the funnel region around the reference point and
its edges, how close the vehicle is to a bound and its colour, the hull's mesh, the heading
as a quaternion and as the rays of its allowed range, the reference path.

Each is a function of numbers in, numbers out, tested alone (tests/web/test_view.py). The
scene uses the inertial frame of the simulation directly: x to the right, y up the screen,
psi counter-clockwise from +x about +z.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from sim_core.compiled import compile_scenario
from sim_core.reference import position_reference
from sim_core.scenario import Scenario
from web.columns import COL


def funnel_closeness(e: float, ebar: float, elow: float) -> float:
    """How close an error is to its funnel bound: 0 at the centre, 1 on the bound.

    The funnel is ``-elow < e < ebar``; a positive error is measured against ``ebar``,
    a negative one against ``elow``. Outside the funnel (or a non-finite value) gives 1.
    """
    bound = ebar if e >= 0 else elow
    if not (math.isfinite(e) and math.isfinite(bound)) or bound <= 0:
        return 1.0
    return float(min(1.0, abs(e) / bound))


def closeness_color(c: float) -> tuple[int, int, int]:
    """Green (0, far from the bound) through amber (0.5) to red (1, on the bound)."""
    c = float(np.clip(c, 0.0, 1.0)) if math.isfinite(c) else 1.0
    green, amber, red = np.array((40, 170, 80)), np.array((240, 180, 30)), np.array((220, 40, 40))
    rgb = green + (amber - green) * (c / 0.5) if c <= 0.5 else amber + (red - amber) * ((c - 0.5) / 0.5)
    r, g, b = (int(round(v)) for v in rgb)
    return r, g, b


def funnel_box(row: np.ndarray) -> tuple[tuple[float, float], tuple[float, float], float]:
    """The prescribed-performance region in the plane around the reference point.

    The vehicle position ``(x, y) = (x_d + e_x, y_d + e_y)`` must stay in the box
    ``x_d + (-elow_x, ebar_x)`` by ``y_d + (-elow_y, ebar_y)``. Returns its centre, its size
    (width in x, height in y, m) and the closeness to the nearer bound (0 .. 1).
    """
    xd, yd = row[COL["x_d"]], row[COL["y_d"]]
    ebx, elx = row[COL["ebar_x"]], row[COL["elow_x"]]
    eby, ely = row[COL["ebar_y"]], row[COL["elow_y"]]
    centre = (float(xd + (ebx - elx) / 2), float(yd + (eby - ely) / 2))
    size = (float(ebx + elx), float(eby + ely))
    c = max(funnel_closeness(row[COL["e_x"]], ebx, elx), funnel_closeness(row[COL["e_y"]], eby, ely))
    return centre, size, c


def xyz(v: np.ndarray | tuple[float, ...]) -> tuple[float, float, float]:
    """A point as the (x, y, z) float triple viser's handles take."""
    x, y, z = (float(c) for c in v)
    return x, y, z


def yaw_wxyz(psi: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``psi`` (rad) about +z."""
    return (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))


def hull_mesh(
    length: float = 3.0, radius: float = 0.3, n_ring: int = 16, n_len: int = 14
) -> tuple[np.ndarray, np.ndarray]:
    """A torpedo hull along +x (nose at +length/2) with a vertical tail fin.

    Returns (vertices (N, 3) float32, faces (M, 3) uint32). The body is a surface of
    revolution with a rounded nose and a tapered tail; the fin says which way is up and
    makes the heading readable from above.
    """
    s = np.linspace(-1.0, 1.0, n_len)
    # radius profile: blunt nose (s -> 1), long taper to the tail (s -> -1)
    nose = np.sqrt(np.clip(1 - s**4, 0, 1))
    tail = np.clip(0.25 + 0.75 * (1 + s) ** 0.6, 0, 1)
    prof = radius * np.where(s > 0, nose, tail)
    prof[0] = prof[-1] = 0.0
    xs = s * length / 2
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    verts = [(x, r * np.cos(a), r * np.sin(a)) for x, r in zip(xs, prof) for a in ang]
    faces = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            a, b = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            c, d = a + n_ring, b + n_ring
            faces += [(a, c, b), (b, c, d)]
    # tail fin: a triangle standing on the tail, two-sided (two windings)
    base = len(verts)
    verts += [
        (-length / 2 + 0.1, 0.0, 0.0),
        (-length / 2 + 0.7, 0.0, radius),
        (-length / 2 + 0.05, 0.0, radius * 2.6),
    ]
    faces += [(base, base + 1, base + 2), (base, base + 2, base + 1)]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


def reference_path(scenario: Scenario, n: int = 800) -> np.ndarray:
    """The reference (x_d, y_d) of a scenario over its duration, (n, 2) m, from sim_core
    (read-only: the same array is handed to every tab that draws that scenario)."""
    return _reference_path(scenario.model_dump_json(), n)


@functools.lru_cache(maxsize=64)
def _reference_path(scenario_json: str, n: int) -> np.ndarray:
    # a point costs a call into the compiled reference (~0.1 ms): 125 ms for a demo's 1,000
    # points, paid by each tab as it opened and at each Run, where 50 tabs open the same few
    # scenarios (in a full room, seconds of the event loop)
    scenario = Scenario.model_validate_json(scenario_json)
    p, tab = compile_scenario(scenario)
    ts = np.linspace(0.0, scenario.duration, n)
    path = np.array([position_reference(t, p, tab)[:2] for t in ts], dtype=np.float64)
    path.flags.writeable = False
    return path


#: the four edges of the funnel rectangle: (axis, side), side +1 the upper bound ebar, -1 the
#: lower bound elow; in this order in ``funnel_edges``
FUNNEL_EDGES = (("x", 1), ("x", -1), ("y", 1), ("y", -1))


def side_closeness(e: float, ebar: float, elow: float, side: int) -> float:
    """How close ``e`` is to one bound of ``-elow < e < ebar``: 0 when it is on the other
    side of zero, 1 on (or past) the bound; a non-finite value gives 1."""
    if not all(math.isfinite(v) for v in (e, ebar, elow)):
        return 1.0
    bound = ebar if side > 0 else elow
    if bound <= 0:
        return 1.0
    return float(min(1.0, max(0.0, side * e) / bound))


def funnel_edges(
    row: np.ndarray, thickness: float
) -> list[tuple[tuple[float, float], tuple[float, float], float]]:
    """The outline of the funnel region at ``row`` as four bars, in the order of
    ``FUNNEL_EDGES`` (the edge x = x_d + ebar_x first): each its centre (x, y), its size
    (in x, in y; ``thickness`` across) and how close the vehicle is to that bound (0 .. 1)."""
    xd, yd = float(row[COL["x_d"]]), float(row[COL["y_d"]])
    x0, x1 = xd - float(row[COL["elow_x"]]), xd + float(row[COL["ebar_x"]])
    y0, y1 = yd - float(row[COL["elow_y"]]), yd + float(row[COL["ebar_y"]])
    w, h, t = x1 - x0 + thickness, y1 - y0 + thickness, thickness
    shapes = (
        ((x1, (y0 + y1) / 2), (t, h)),
        ((x0, (y0 + y1) / 2), (t, h)),
        (((x0 + x1) / 2, y1), (w, t)),
        (((x0 + x1) / 2, y0), (w, t)),
    )
    out = []
    for (axis, side), (centre, size) in zip(FUNNEL_EDGES, shapes):
        e, ebar, elow = (float(row[COL[f"{k}_{axis}"]]) for k in ("e", "ebar", "elow"))
        out.append((centre, size, side_closeness(e, ebar, elow, side)))
    return out


def offending_bound(row: np.ndarray) -> tuple[str, int]:
    """The (axis, side) of ``FUNNEL_EDGES`` plus ("psi", +-1) whose bound the error is
    nearest (or furthest past): where a diverged run left its funnel."""
    best, where = -1.0, ("x", 1)
    for axis in ("x", "y", "psi"):
        e, ebar, elow = (float(row[COL[f"{k}_{axis}"]]) for k in ("e", "ebar", "elow"))
        for side in (1, -1):
            bound = ebar if side > 0 else elow
            ratio = side * e / bound if math.isfinite(e) and bound > 0 else math.inf
            if ratio > best:
                best, where = ratio, (axis, side)
    return where


def heading_rays(row: np.ndarray, radius: float) -> list[tuple[tuple[float, float], float]]:
    """The allowed heading range as two rays of length ``radius`` from the vehicle, at
    psi_alpha - elow_psi and psi_alpha + ebar_psi (e_psi = psi - psi_alpha must stay
    between them): each ray's midpoint (x, y) and its angle (rad)."""
    x, y = float(row[COL["x"]]), float(row[COL["y"]])
    centre = float(row[COL["psi_alpha"]])
    out = []
    for a in (centre - float(row[COL["elow_psi"]]), centre + float(row[COL["ebar_psi"]])):
        out.append(((x + radius / 2 * math.cos(a), y + radius / 2 * math.sin(a)), a))
    return out
