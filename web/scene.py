"""The 3D scene of one tab: nodes named like paths under ``/world``.

``/world/grid`` the ground; ``/world/reference/path`` (whole, faint), ``.../ahead`` (the next
``AHEAD_S`` seconds, bright); ``/world/reference/now``, a frame at the reference point that
carries what is drawn around it, placed relative to it (one write moves them all):
``.../now/point`` (where the vehicle should be now) and ``.../now/funnel`` (the
prescribed-performance region around it: a translucent fill, with ``.../now/funnel_edge/*``,
its edges coloured by margin, and ``.../now/funnel_x``, ``.../now/funnel_y``,
``.../now/funnel_psi``, its half-widths written beside it); ``/world/heading/ray/*`` (the
allowed heading range, two rays from the vehicle); ``/world/alarm/*`` (where a diverged run left
its funnel: a red ring at the vehicle and the sentence); ``/world/{law}/vehicle`` (a hull
with a heading line) and ``/world/{law}/trail/*`` for the paper's law (``ppc``) and the
comparison law (``com``). Live runs append trail chunks; a replay redraws one trail node.
Every node of the region is created once and then updated in place.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from sim_core.scenario import Scenario
from web import geometry, wording
from web.columns import COL

LAW_COLOURS = {"ppc": (30, 110, 230), "com": (230, 120, 20)}
REFERENCE_COLOUR = (200, 30, 160)
AHEAD_S = 10.0  # the bright part of the reference: this many seconds ahead of the point
# camera from the vehicle, m: close enough that the funnel's steady width (1.6 m in the
# demos) is a clear region around the vehicle, far enough for its start width (8 m)
FOLLOW_OFFSET = np.array([-2.0, -9.0, 13.0])
OUTLINE_PX = 5.0  # the alarm ring, screen pixels
EDGE_M = 0.12  # the funnel outline's bars, m across
ALARM_RED = (220, 30, 30)
WEDGE_RADIUS = 3.0  # m
LABEL_SCALE = 1.4  # the half-widths beside the funnel, x viser's default label size
REPLAY_TRAIL_POINTS = 4000
#: the divergence sentence is written in lines of at most this many characters, centred
#: under the vehicle: one line of 100 ran off the canvas (540 px at 1280x800)
SENTENCE_CHARS = 34


def wrap_label(text: str, width: int = SENTENCE_CHARS) -> str:
    """``text`` in lines of at most ``width`` characters (a longer word keeps its own line)."""
    return "\n".join(textwrap.wrap(text, width, break_long_words=False)) or text


def _segments(xy: np.ndarray, z: float) -> np.ndarray | None:
    """(N-1, 2, 3) float32 line segments through the finite points of ``xy`` (N, 2)."""
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 2:
        return None
    pts = np.c_[xy, np.full(len(xy), z)].astype(np.float32)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def _mm10(v: float) -> float:
    """A size or an offset in m to 0.1 mm: finer than any screen shows the scene, so a
    funnel that has settled to its final width stops sending its sizes and offsets (they
    moved by 1e-9 m a frame)."""
    return round(v, 4)


def start_row(sc: Scenario, reference_xy: np.ndarray) -> np.ndarray:
    """A row of the scenario at t = 0 as far as the scene draws it: the reference point, the
    vehicle's start, the funnel's bounds at t = 0, errors of 0 (the region's colour: inside)."""
    row = np.zeros(len(COL))
    x0, y0, psi0 = sc.initial.eta
    row[COL["x_d"]], row[COL["y_d"]] = float(reference_xy[0]), float(reference_xy[1])
    row[COL["x"]], row[COL["y"]], row[COL["psi"]] = float(x0), float(y0), float(psi0)
    row[COL["psi_alpha"]] = float(psi0)
    for axis in ("x", "y", "psi"):
        fa = getattr(sc.funnel, axis)
        row[COL[f"ebar_{axis}"]], row[COL[f"elow_{axis}"]] = fa.ebar0, fa.elow0
    return row


def start_camera(sc: Scenario) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of the follow camera on a scenario's start of reference."""
    start = np.array([*geometry.reference_path(sc, n=2)[0], 0.0])
    return geometry.xyz(start + FOLLOW_OFFSET), geometry.xyz(start)


class SceneView:
    def __init__(self, client: viser.ClientHandle):
        self.client = client
        scene = client.scene
        verts, faces = geometry.hull_mesh()
        self.vehicles = {}
        for law in ("ppc", "com"):
            frame = scene.add_frame(f"/world/{law}/vehicle", show_axes=False, visible=(law == "ppc"))
            scene.add_mesh_simple(
                f"/world/{law}/vehicle/hull", verts, faces, color=LAW_COLOURS[law], flat_shading=False
            )
            scene.add_line_segments(
                f"/world/{law}/vehicle/heading",
                np.array([[[1.5, 0, 0], [4.0, 0, 0]]], dtype=np.float32),
                colors=LAW_COLOURS[law],
                thickness=0.12,
            )
            self.vehicles[law] = frame
        self.now = scene.add_frame("/world/reference/now", show_axes=False)
        self.ref_point = scene.add_icosphere(
            "/world/reference/now/point", radius=0.35, color=REFERENCE_COLOUR
        )
        self.follow = True
        self._grid: viser.GridHandle | None = None
        self._path: viser.LineSegmentsHandle | None = None
        self._ahead: viser.LineSegmentsHandle | None = None
        self._funnel: viser.BoxHandle | None = None
        self._region: dict[str, Any] = {}  # edges, rays, labels: created with the first funnel row
        self._alarm: dict[str, Any] = {}
        self._ref_t = np.zeros(0)
        self._ref_xy = np.zeros((0, 2))
        self._trails: dict[str, list[viser.LineSegmentsHandle]] = {"ppc": [], "com": []}
        self._drawn = {"ppc": 0, "com": 0}
        self._ahead_span: tuple[int, int] | None = None  # the samples of the path ahead drawn
        self._written: dict[int, dict[str, Any]] = {}  # id(handle) -> prop -> value last written

    def _put(self, handle: Any, **props: Any) -> None:
        """Assign ``props`` to ``handle``, each only if it differs from the value last
        assigned here. viser skips an unchanged value too, but only after casting it (the
        larger part of a draw's cost, for some 40 writes a draw), and sends a float that moved
        by 1e-9. A prop written through here is written only through here."""
        last = self._written.setdefault(id(handle), {})
        for name, value in props.items():
            if last.get(name) != value:
                setattr(handle, name, value)
                last[name] = value

    # --- the reference ------------------------------------------------------------------

    def draw_reference(self, sc: Scenario) -> None:
        """Ground grid sized to the path, the whole reference path, vehicles at their start."""
        scene = self.client.scene
        n = int(min(4000, max(400, sc.duration * 4)))
        self._ref_t = np.linspace(0.0, sc.duration, n)
        self._ref_xy = geometry.reference_path(sc, n=n)
        lo, hi = self._ref_xy.min(axis=0), self._ref_xy.max(axis=0)
        centre, extent = (lo + hi) / 2, float(max(hi - lo)) + 40.0
        for h in (self._grid, self._path):
            if h is not None:
                h.remove()
        self._grid = scene.add_grid(
            "/world/grid",
            width=extent,
            height=extent,
            plane="xy",
            cell_size=5.0,
            section_size=25.0,
            position=(float(centre[0]), float(centre[1]), -0.3),
        )
        segments = _segments(self._ref_xy, -0.06)
        if segments is not None:  # a path of one point has nothing to draw
            self._path = scene.add_line_segments(
                "/world/reference/path", segments, colors=(225, 170, 210), thickness=0.05
            )
        start = np.array([*self._ref_xy[0], 0.0])
        self._put(self.now, position=geometry.xyz(start))
        self._ahead_span = None  # a new path: its part ahead is drawn anew
        self._draw_ahead(0.0)
        x0, y0, psi0 = sc.initial.eta
        for frame in self.vehicles.values():
            self._put(frame, position=(float(x0), float(y0), 0.0), wxyz=geometry.yaw_wxyz(float(psi0)))
        # the funnel region as it starts, before any run: shown at once, and its nodes made
        # now, not as a run's first frame arrives (a browser drawing with software GL took
        # seconds over new nodes; a run then only moves, resizes and recolours them)
        self._draw_funnel(start_row(sc, self._ref_xy[0]))
        if self.follow:
            self._look(start)

    def _draw_ahead(self, t: float) -> None:
        if not len(self._ref_t):
            return
        i0, i1 = np.searchsorted(self._ref_t, [t, t + AHEAD_S])
        span = (int(i0), int(i1))
        if span == self._ahead_span:  # the same samples: the node drawn holds them already
            return
        self._ahead_span = span
        segs = _segments(self._ref_xy[max(0, i0 - 1) : i1 + 1], -0.04)
        if self._ahead is not None:
            self._ahead.remove()
            self._ahead = None
        if segs is not None:
            self._ahead = self.client.scene.add_line_segments(
                "/world/reference/ahead", segs, colors=REFERENCE_COLOUR, thickness=0.1
            )

    # --- runs -----------------------------------------------------------------------------

    def clear_runs(self) -> None:
        for law in self._trails:
            for h in self._trails[law]:
                h.remove()
            self._trails[law] = []
            self._drawn[law] = 0
        # the funnel's nodes stay, to be moved by the next run (draw_reference puts them at
        # its start); what marked a divergence goes
        self.clear_divergence()
        self.vehicles["com"].visible = False

    @property
    def divergence_marked(self) -> bool:
        """A divergence's ring and sentence are in the scene."""
        return "sentence" in self._alarm

    def clear_divergence(self) -> None:
        """What ``mark_divergence`` drew goes: the ring, the sentence, the red bound (the
        funnel's next draw colours it by margin again)."""
        for mark in (self._alarm.get("ring"), self._alarm.get("sentence")):
            if mark is not None:
                mark.remove()
        self._alarm = {}

    def show_laws(self, laws: Sequence[str]) -> None:
        self.vehicles["com"].visible = "com" in laws and len(laws) > 1

    def pose(self, law: str, row: np.ndarray) -> None:
        x, y, psi = (float(row[COL[k]]) for k in ("x", "y", "psi"))
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(psi):
            self._put(self.vehicles[law], position=(x, y, 0.0), wxyz=geometry.yaw_wxyz(psi))

    def append_trail(self, law: str, rows: np.ndarray) -> None:
        """Draw the rows received since the last call as one new trail chunk (joined to it)."""
        start = max(0, self._drawn[law] - 1)
        segs = _segments(rows[start:, [COL["x"], COL["y"]]], 0.0)
        if segs is not None:
            name = f"/world/{law}/trail/{len(self._trails[law])}"
            self._trails[law].append(
                self.client.scene.add_line_segments(name, segs, colors=LAW_COLOURS[law], thickness=0.12)
            )
            self._drawn[law] = len(rows)

    def replace_trail(self, law: str, rows: np.ndarray) -> None:
        """One trail node through ``rows`` (thinned to REPLAY_TRAIL_POINTS), for a replay."""
        for h in self._trails[law]:
            h.remove()
        self._trails[law] = []
        stride = max(1, len(rows) // REPLAY_TRAIL_POINTS)
        xy = rows[::stride, [COL["x"], COL["y"]]]
        if len(rows) and stride > 1:
            xy = np.vstack([xy, rows[-1:, [COL["x"], COL["y"]]]])
        segs = _segments(xy, 0.0)
        if segs is not None:
            self._trails[law].append(
                self.client.scene.add_line_segments(
                    f"/world/{law}/trail/0", segs, colors=LAW_COLOURS[law], thickness=0.12
                )
            )
        self._drawn[law] = len(rows)

    def reference_at(self, row: np.ndarray) -> None:
        """The reference point, the path ahead, the funnel box and the camera at ``row``."""
        xd, yd = float(row[COL["x_d"]]), float(row[COL["y_d"]])
        if not (math.isfinite(xd) and math.isfinite(yd)):
            return
        self._put(self.now, position=(xd, yd, 0.0))
        self._draw_ahead(float(row[COL["t"]]))
        self._draw_funnel(row)
        if self.follow:
            target = np.array([float(row[COL["x"]]), float(row[COL["y"]]), 0.0])
            if np.all(np.isfinite(target)):
                self._look(target)

    def _draw_funnel(self, row: np.ndarray) -> None:
        """The funnel box (a translucent fill) and its region at ``row``, placed relative to
        ``/world/reference/now`` (the caller has put it at the row's reference point)."""
        centre, size, c = geometry.funnel_box(row)
        xd, yd = float(row[COL["x_d"]]), float(row[COL["y_d"]])
        if all(math.isfinite(v) for v in (*centre, *size)) and min(size) > 0:
            dims = (_mm10(size[0]), _mm10(size[1]), 0.04)
            pos = (_mm10(centre[0] - xd), _mm10(centre[1] - yd), -0.05)
            colour = geometry.closeness_color(c)
            if self._funnel is None:
                self._funnel = self.client.scene.add_box(
                    "/world/reference/now/funnel",
                    color=colour,
                    dimensions=dims,
                    position=pos,
                    opacity=0.25,
                    cast_shadow=False,
                    receive_shadow=False,
                )
                self._written[id(self._funnel)] = {"dimensions": dims, "position": pos, "color": colour}
            else:
                self._put(self._funnel, dimensions=dims, position=pos, color=colour)
            self._draw_region(row)

    def _draw_region(self, row: np.ndarray) -> None:
        """The funnel's outline (four bars, each by its margin), its half-widths beside it,
        and the heading range (two rays from the vehicle).

        Every node is a box or a label moved, resized and recoloured in place: viser 1.1.1's
        client keeps the geometry a line-segments or mesh node was created with when its
        points or vertices are assigned, and nodes created anew each frame arrive seconds
        late under software GL (the trail chunks show that lag)."""
        scene, r = self.client.scene, self._region
        xd, yd = float(row[COL["x_d"]]), float(row[COL["y_d"]])
        ebar = {a: float(row[COL[f"ebar_{a}"]]) for a in ("x", "y", "psi")}
        elow = {a: float(row[COL[f"elow_{a}"]]) for a in ("x", "y", "psi")}
        if not all(math.isfinite(v) for v in (*ebar.values(), *elow.values(), xd, yd)):
            return
        for k, (centre, size, c) in enumerate(geometry.funnel_edges(row, EDGE_M)):
            dims = (_mm10(size[0]), _mm10(size[1]), 0.06)
            pos = (_mm10(centre[0] - xd), _mm10(centre[1] - yd), 0.0)
            colour = ALARM_RED if self._alarm.get("edge") == k else geometry.closeness_color(c)
            self._region_box(
                f"edge{k}", f"/world/reference/now/funnel_edge/{k}", colour, pos, dimensions=dims
            )
        c_psi = geometry.funnel_closeness(float(row[COL["e_psi"]]), ebar["psi"], elow["psi"])
        rays = geometry.heading_rays(row, WEDGE_RADIUS)
        ray_ok = all(math.isfinite(v) for (cx, cy), a in rays for v in (cx, cy, a))
        for k, ((cx, cy), a) in enumerate(rays if ray_ok else []):
            colour = ALARM_RED if self._alarm.get("edge") == "psi" else geometry.closeness_color(c_psi)
            self._region_box(
                f"ray{k}",
                f"/world/heading/ray/{k}",
                colour,
                (cx, cy, 0.05),
                wxyz=geometry.yaw_wxyz(a),
                dimensions=(WEDGE_RADIUS, EDGE_M * 0.6, 0.04),
            )
        psi_text = wording.half_width_text(
            math.degrees(ebar["psi"]), math.degrees(elow["psi"]), "°", digits=0
        )
        labels = (
            (
                "x",
                "/world/reference/now/funnel_x",
                "x " + wording.half_width_text(ebar["x"], elow["x"], "m"),
                (_mm10(ebar["x"] + 0.3), 0.0, 0.1),
                "center-left",
            ),
            (
                "y",
                "/world/reference/now/funnel_y",
                "y " + wording.half_width_text(ebar["y"], elow["y"], "m"),
                (0.0, _mm10(ebar["y"] + 0.3), 0.1),
                "bottom-center",
            ),
            # below the box: the x label is right of it, the y label above it, so a large box
            # (or a wide heading range) never puts two labels on one another
            (
                "psi",
                "/world/reference/now/funnel_psi",
                "heading " + psi_text,
                (0.0, _mm10(-elow["y"] - 0.3), 0.1),
                "top-center",
            ),
        )
        anchor: Any
        for key, name, text, at, anchor in labels:
            if key not in r:
                r[key] = scene.add_label(
                    name, text, position=at, anchor=anchor, font_screen_scale=LABEL_SCALE
                )
                self._written[id(r[key])] = {"text": text, "position": at}
            else:
                self._put(r[key], text=text, position=at)

    def _region_box(
        self,
        key: str,
        name: str,
        color: tuple[int, int, int],
        position: tuple[float, float, float],
        wxyz: tuple[float, float, float, float] | None = None,
        dimensions: tuple[float, float, float] = (1.0, 1.0, 1.0),
    ) -> None:
        """A box of the region: created once, then moved, resized, turned and recoloured in
        place (see :meth:`_draw_region`)."""
        box = self._region.get(key)
        turn = wxyz if wxyz is not None else (1.0, 0.0, 0.0, 0.0)
        if box is None:
            box = self._region[key] = self.client.scene.add_box(
                name,
                color=color,
                dimensions=dimensions,
                position=position,
                wxyz=turn,
                cast_shadow=False,
                receive_shadow=False,
            )
            self._written[id(box)] = {
                "dimensions": dimensions,
                "position": position,
                "color": color,
                "wxyz": turn,
            }
            return
        self._put(box, dimensions=dimensions, position=position, color=color)
        if wxyz is not None:
            self._put(box, wxyz=wxyz)

    def mark_divergence(self, row: np.ndarray, sentence: str) -> None:
        """Where a run left its funnel: the offending bound red, a red ring at the vehicle,
        and ``sentence`` written beside it."""
        scene = self.client.scene
        axis, side = geometry.offending_bound(row)
        for h in (self._alarm.pop("ring", None), self._alarm.pop("sentence", None)):
            if h is not None:
                h.remove()
        self._alarm["edge"] = "psi" if axis == "psi" else geometry.FUNNEL_EDGES.index((axis, side))
        self.reference_at(row)
        x, y = float(row[COL["x"]]), float(row[COL["y"]])
        if not (math.isfinite(x) and math.isfinite(y)):
            x, y = float(row[COL["x_d"]]), float(row[COL["y_d"]])
        ring = np.linspace(0.0, 2 * math.pi, 33)
        pts = np.c_[x + 1.6 * np.cos(ring), y + 1.6 * np.sin(ring), np.full(33, 0.1)].astype(np.float32)
        self._alarm["ring"] = scene.add_line_segments(
            "/world/alarm/ring",
            np.stack([pts[:-1], pts[1:]], axis=1),
            colors=ALARM_RED,
            thickness=OUTLINE_PX,
            thickness_units="screen",
        )
        self._alarm["sentence"] = scene.add_label(
            "/world/alarm/sentence",
            wrap_label(sentence),
            position=(x, y - 1.8, 0.1),
            anchor="top-center",
            font_screen_scale=LABEL_SCALE * 1.3,
        )

    def look_at_start(self) -> None:
        """Put the camera on the reference's start again, sent even if viser believes the
        camera is already there (it skips a set to the value it last set)."""
        if not len(self._ref_xy):
            return
        start = np.array([*self._ref_xy[0], 0.0])
        camera = self.client.camera
        camera.position = geometry.xyz(start + FOLLOW_OFFSET * 1.001)
        self._look(start)

    def _look(self, target: np.ndarray) -> None:
        # position first: viser moves look_at along with a new position
        camera = self.client.camera
        camera.position = geometry.xyz(target + FOLLOW_OFFSET)
        camera.look_at = geometry.xyz(target)
