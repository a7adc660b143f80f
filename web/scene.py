"""The 3D scene of one tab: nodes named like paths under ``/world``.

``/world/grid`` the ground; ``/world/reference/path`` (whole, faint), ``.../ahead`` (the next
``AHEAD_S`` seconds, bright), ``.../point`` (where the vehicle should be now) and
``.../funnel`` (the prescribed-performance box around it); ``/world/{law}/vehicle`` (a hull
with a heading line) and ``/world/{law}/trail/*`` for the paper's law (``ppc``) and the
comparison law (``com``). Live runs append trail chunks; a replay redraws one trail node.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from sim_core.scenario import Scenario
from web import view
from web.view import COL

LAW_COLOURS = {"ppc": (30, 110, 230), "com": (230, 120, 20)}
REFERENCE_COLOUR = (200, 30, 160)
AHEAD_S = 10.0  # the bright part of the reference: this many seconds ahead of the point
FOLLOW_OFFSET = np.array([-4.0, -16.0, 24.0])  # camera from the vehicle, m
REPLAY_TRAIL_POINTS = 4000


def _segments(xy: np.ndarray, z: float) -> np.ndarray | None:
    """(N-1, 2, 3) float32 line segments through the finite points of ``xy`` (N, 2)."""
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 2:
        return None
    pts = np.c_[xy, np.full(len(xy), z)].astype(np.float32)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def start_camera(sc: Scenario) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of the follow camera on a scenario's start of reference."""
    start = np.array([*view.reference_path(sc, n=2)[0], 0.0])
    return view.xyz(start + FOLLOW_OFFSET), view.xyz(start)


class SceneView:
    def __init__(self, client: viser.ClientHandle):
        self.client = client
        scene = client.scene
        verts, faces = view.hull_mesh()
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
        self.ref_point = scene.add_icosphere("/world/reference/point", radius=0.35, color=REFERENCE_COLOUR)
        self.follow = True
        self._grid: viser.GridHandle | None = None
        self._path: viser.LineSegmentsHandle | None = None
        self._ahead: viser.LineSegmentsHandle | None = None
        self._funnel: viser.BoxHandle | None = None
        self._ref_t = np.zeros(0)
        self._ref_xy = np.zeros((0, 2))
        self._trails: dict[str, list] = {"ppc": [], "com": []}
        self._drawn = {"ppc": 0, "com": 0}

    # --- the reference ------------------------------------------------------------------

    def draw_reference(self, sc: Scenario) -> None:
        """Ground grid sized to the path, the whole reference path, vehicles at their start."""
        scene = self.client.scene
        n = int(min(4000, max(400, sc.duration * 4)))
        self._ref_t = np.linspace(0.0, sc.duration, n)
        self._ref_xy = view.reference_path(sc, n=n)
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
        self.ref_point.position = view.xyz(start)
        self._draw_ahead(0.0)
        x0, y0, psi0 = sc.initial.eta
        for frame in self.vehicles.values():
            frame.position = (float(x0), float(y0), 0.0)
            frame.wxyz = view.yaw_wxyz(float(psi0))
        if self.follow:
            self._look(start)

    def _draw_ahead(self, t: float) -> None:
        if not len(self._ref_t):
            return
        i0, i1 = np.searchsorted(self._ref_t, [t, t + AHEAD_S])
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
        if self._funnel is not None:
            self._funnel.remove()
            self._funnel = None
        self.vehicles["com"].visible = False

    def show_laws(self, laws) -> None:
        self.vehicles["com"].visible = "com" in laws and len(laws) > 1

    def pose(self, law: str, row: np.ndarray) -> None:
        x, y, psi = (float(row[COL[k]]) for k in ("x", "y", "psi"))
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(psi):
            frame = self.vehicles[law]
            frame.position = (x, y, 0.0)
            frame.wxyz = view.yaw_wxyz(psi)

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
        self.ref_point.position = (xd, yd, 0.0)
        self._draw_ahead(float(row[COL["t"]]))
        centre, size, c = view.funnel_box(row)
        if all(math.isfinite(v) for v in (*centre, *size)) and min(size) > 0:
            dims, pos = (size[0], size[1], 0.08), (centre[0], centre[1], -0.1)
            colour = view.closeness_color(c)
            if self._funnel is None:
                self._funnel = self.client.scene.add_box(
                    "/world/reference/funnel",
                    color=colour,
                    dimensions=dims,
                    position=pos,
                    opacity=0.35,
                    cast_shadow=False,
                    receive_shadow=False,
                )
            else:
                self._funnel.dimensions, self._funnel.position = dims, pos
                self._funnel.color = colour
        if self.follow:
            target = np.array([float(row[COL["x"]]), float(row[COL["y"]]), 0.0])
            if np.all(np.isfinite(target)):
                self._look(target)

    def look_at_start(self) -> None:
        """Put the camera on the reference's start again, sent even if viser believes the
        camera is already there (it skips a set to the value it last set)."""
        if not len(self._ref_xy):
            return
        start = np.array([*self._ref_xy[0], 0.0])
        camera = self.client.camera
        camera.position = view.xyz(start + FOLLOW_OFFSET * 1.001)
        self._look(start)

    def _look(self, target: np.ndarray) -> None:
        # position first: viser moves look_at along with a new position
        camera = self.client.camera
        camera.position = view.xyz(target + FOLLOW_OFFSET)
        camera.look_at = view.xyz(target)
