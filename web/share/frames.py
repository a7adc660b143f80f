"""A frame of a run's video, drawn with matplotlib (Agg): what the dashboard shows, flat.

Left, the plane seen from above and centred on the vehicle: the reference path (faint, and
bright for the next ``scene.AHEAD_S`` seconds), the reference point, the funnel region
around it (its fill coloured by the nearer bound's margin, each edge by its own, its
half-widths written beside it), the allowed heading range (two rays), the trail and the
hull of each law in the dashboard's colours. Right, e_x, e_y and e_psi between their
bounds up to the frame's time, with a cursor. Above, the caption: the scenario (with what
differs from its preset), the runs and laws, the simulated time and the speed factor. From
a diverged run's end on, a red ring where it was lost and the plain sentence of its end.

One figure is made per video and its artists are updated in place frame after frame.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon, Rectangle
from scipy.spatial import ConvexHull

from sim_core.scenario import Scenario
from web import geometry, plot_data, wording
from web.columns import COL
from web.plots import BOUND_STROKE, COMPARE_STROKES, FUNNEL_UNITS, LAW_STROKES
from web.scene import AHEAD_S, ALARM_RED, EDGE_M, LAW_COLOURS, REFERENCE_COLOUR, WEDGE_RADIUS, wrap_label
from web.share.source import RunRecord, Shared

#: an artist (a patch) of the moving part of a frame, as it was added
ArtistT = TypeVar("ArtistT", bound=Artist)
PatchT = TypeVar("PatchT", bound=Patch)

DPI = 100
PATH_FAINT = "#e1aad2"  # the scene's whole reference path, (225, 170, 210)
#: the plane shows at least this many metres either side of the vehicle
MIN_HALF_VIEW_M = 6.0
TRAIL_POINTS = 3000  # a trail is thinned evenly to at most this many points
#: the view is centred on the vehicle again once it is this share of the half-width away
RECENTRE = 0.5
CENTRE_STEP_S = 0.05  # s: the time grid the view's centre is decided on
#: the divergence sentence's line length on the plane (the scene's, a little wider)
SENTENCE_CHARS = 48


def rgb(c: tuple[int, int, int]) -> tuple[float, float, float]:
    """An 8-bit colour as matplotlib's 0 .. 1 triple."""
    return (c[0] / 255, c[1] / 255, c[2] / 255)


def hull_outline() -> np.ndarray:
    """The dashboard's hull (:func:`web.geometry.hull_mesh`) seen from above: the convex
    outline of its vertices in the plane, (k, 2) m, nose along +x."""
    verts, _ = geometry.hull_mesh()
    xy = verts[:, :2].astype(np.float64)
    outline: np.ndarray = xy[ConvexHull(xy).vertices]
    return outline


def caption_runs(shared: Shared) -> str:
    """``run 1a2b (paper (32)) beside run 3c4d (comparison (51))``."""
    return " beside ".join(f"run {r.view.id} ({wording.LAW_NAMES.get(r.law, r.law)})" for r in shared)


def half_view(shared: Shared, t_from: float, t_to: float) -> float:
    """Metres shown either side of the vehicle: the widest funnel in the window, with room
    for its labels, and at least ``MIN_HALF_VIEW_M``."""
    rows = shared[0].rows
    t = rows[:, COL["t"]]
    sel = rows[(t >= t_from) & (t <= t_to)]
    if not len(sel):
        return MIN_HALF_VIEW_M
    widths = [sel[:, COL[f"ebar_{a}"]] + sel[:, COL[f"elow_{a}"]] for a in ("x", "y")]
    widest = float(np.nanmax(np.concatenate(widths))) if len(sel) else 0.0
    return max(MIN_HALF_VIEW_M, 0.5 * widest + 3.0) if math.isfinite(widest) else MIN_HALF_VIEW_M


class FrameDrawer:
    """Draws the frames of ``shared`` (a run, or a compare pair) at ``width`` x ``height``
    pixels for a window of simulated time; :meth:`draw` gives one as RGB bytes."""

    def __init__(self, shared: Shared, width: int, height: int, t_from: float, t_to: float, speed: float):
        self.shared, self.speed = shared, speed
        self.width, self.height = width, height
        self.t_from, self.t_to = t_from, t_to
        self.fig = Figure(figsize=(width / DPI, height / DPI), dpi=DPI, facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        font = max(6.0, 11.0 * min(width / 1280, height / 720))
        self.font = font
        first = shared[0]
        scenario = Scenario.from_record(first.view.scenario)
        grid = self.fig.add_gridspec(3, 1, left=0.59, right=0.985, top=0.87, bottom=0.08, hspace=0.45)
        self.plane = self.fig.add_axes((0.045, 0.08, 0.5, 0.71))
        self.errors = [self.fig.add_subplot(grid[i, 0]) for i in range(3)]
        self.fig.text(
            0.01, 0.985, wording.scenario_label(scenario), fontsize=font * 1.25, weight="bold", va="top"
        )
        self.fig.text(
            0.01,
            0.935,
            f"{caption_runs(shared)}   ·   speed {speed:g}x (simulated s per second of video)",
            fontsize=font,
            va="top",
        )
        # the one text of the caption that changes, short: text is most of a frame's cost
        self.clock = self.fig.text(0.99, 0.985, "", fontsize=font * 1.25, weight="bold", va="top", ha="right")
        self._plane_setup(scenario)
        self._errors_setup()
        self.centre_t, self.centre_xy = self._centres()
        self.texts = [self.clock]
        for artist in self.texts:
            artist.set_animated(True)
        self.background = None  # everything not animated, drawn once (copy_from_bbox)

    # --- set up, once ------------------------------------------------------------------------

    def _plane_setup(self, scenario: Scenario) -> None:
        """The plane: every artist drawn relative to the vehicle (the view follows it), over
        a static background; the grid lines move under it."""
        ax, font = self.plane, self.font
        self.half = half_view(self.shared, self.t_from, self.t_to)
        ax.set_xlim(-self.half, self.half)
        ax.set_ylim(-self.half, self.half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        self.grid_step = nice_step(self.half / 3)
        ax.set_xlabel(f"x (m): the view follows the vehicle; grid {self.grid_step:g} m", fontsize=font * 0.9)
        ax.set_ylabel("y (m)", fontsize=font * 0.9)
        n = int(min(4000, max(400, scenario.duration * 4)))
        self.ref_t = np.linspace(0.0, scenario.duration, n)
        self.ref_xy = geometry.reference_path(scenario, n=n)
        self.plane_artists: list[Artist] = []

        def add(artist: ArtistT) -> ArtistT:
            artist.set_animated(True)
            self.plane_artists.append(artist)
            return artist

        def add_patch(patch: PatchT) -> PatchT:
            ax.add_patch(patch)
            return add(patch)

        self.grid = add(ax.plot([], [], color="#e4e4e4", linewidth=0.8, zorder=0)[0])
        self.path = add(ax.plot([], [], color=PATH_FAINT, linewidth=1.2, zorder=1)[0])
        self.ahead = add(ax.plot([], [], color=rgb(REFERENCE_COLOUR), linewidth=2.4, zorder=2)[0])
        self.fill = add_patch(Rectangle((0, 0), 1, 1, alpha=0.25, linewidth=0, zorder=3))
        self.edges = [
            add_patch(Rectangle((0, 0), 1, 1, linewidth=0, zorder=4)) for _ in geometry.FUNNEL_EDGES
        ]
        self.rays = [add(ax.plot([], [], linewidth=2.0, zorder=4)[0]) for _ in range(2)]
        label: dict[str, Any] = {
            "fontsize": self.font * 0.85,
            "zorder": 6,
            "color": "#333333",
            "clip_on": True,
        }
        self.label_x = add(ax.text(0, 0, "", ha="left", va="center", **label))
        self.label_y = add(ax.text(0, 0, "", ha="center", va="bottom", **label))
        self.label_psi = add(ax.text(0, 0, "", ha="center", va="top", **label))
        self.ref_point = add(ax.plot([], [], "o", color=rgb(REFERENCE_COLOUR), markersize=7, zorder=7)[0])
        self.outline = hull_outline()
        self.trails, self.hulls, self.headings = {}, {}, {}
        for run in self.shared:
            colour = rgb(LAW_COLOURS.get(run.law, (90, 90, 90)))
            self.trails[run.law] = add(ax.plot([], [], color=colour, linewidth=2.0, zorder=5)[0])
            hull = Polygon(
                self.outline, closed=True, facecolor=colour, edgecolor="black", linewidth=0.6, zorder=8
            )
            self.hulls[run.law] = add_patch(hull)
            self.headings[run.law] = add(ax.plot([], [], color=colour, linewidth=2.2, zorder=8)[0])
        self.lost_ring = add_patch(
            Circle((0, 0), 1.6, fill=False, edgecolor=rgb(ALARM_RED), linewidth=3, zorder=9)
        )
        handles: list[Artist] = [
            Line2D(
                [],
                [],
                color=rgb(LAW_COLOURS.get(r.law, (90, 90, 90))),
                linewidth=4,
                label=f"vehicle, {wording.LAW_NAMES.get(r.law, r.law)}",
            )
            for r in self.shared
        ]
        handles += [
            Line2D([], [], color=rgb(REFERENCE_COLOUR), marker="o", linewidth=2, label="reference"),
            Patch(
                facecolor=rgb(geometry.closeness_color(0.0)),
                alpha=0.5,
                label="funnel region (green: far from its bounds, red: on one)",
            ),
        ]
        # above the plane, in the static part of the frame
        self.fig.legend(
            handles=handles,
            loc="lower left",
            bbox_to_anchor=(0.04, 0.795),
            ncol=2,
            fontsize=font * 0.8,
            frameon=False,
        )
        self.sentence = add(
            ax.text(
                0.5,
                0.04,
                "",
                transform=ax.transAxes,
                ha="center",
                va="bottom",
                fontsize=font * 1.05,
                color=rgb(ALARM_RED),
                weight="bold",
                bbox={"facecolor": "white", "edgecolor": rgb(ALARM_RED), "alpha": 0.9, "boxstyle": "round"},
                zorder=20,
            )
        )

    def _errors_setup(self) -> None:
        font = self.font
        first = self.shared[0]
        t = first.rows[:, COL["t"]]
        window = (t >= self.t_from) & (t <= self.t_to)
        self.error_lines: list[dict[str, Line2D]] = []
        self.bound_lines: list[tuple[Line2D, Line2D]] = []
        self.cursors = []
        for k, (ax, a) in enumerate(zip(self.errors, ("x", "y", "psi"))):
            ax.set_xlim(self.t_from, self.t_to)
            ax.tick_params(labelsize=font * 0.8)
            ax.grid(True, color="#e4e4e4", linewidth=0.8)
            ax.set_ylabel(f"e_{a} ({FUNNEL_UNITS[a]})", fontsize=font * 0.9)
            if k == 2:
                ax.set_xlabel("t (s)", fontsize=font * 0.9)
            values = [first.rows[window, COL[f"ebar_{a}"]], first.rows[window, COL[f"elow_{a}"]]]
            lines = {}
            for i, run in enumerate(self.shared):
                colour = LAW_STROKES["ppc"] if i == 0 else COMPARE_STROKES[0]
                (lines[run.law],) = ax.plot(
                    [],
                    [],
                    color=colour,
                    linewidth=1.6,
                    zorder=3,
                    label=wording.LAW_NAMES.get(run.law, run.law),
                )
                lines[run.law].set_animated(True)
                rt = run.rows[:, COL["t"]]
                values.append(run.rows[(rt >= self.t_from) & (rt <= self.t_to), COL[f"e_{a}"]])
            self.error_lines.append(lines)
            upper = ax.plot(
                [], [], color=BOUND_STROKE, linestyle="--", linewidth=1.1, zorder=2, label="bounds"
            )[0]
            lower = ax.plot([], [], color=BOUND_STROKE, linestyle="--", linewidth=1.1, zorder=2)[0]
            upper.set_animated(True)
            lower.set_animated(True)
            self.bound_lines.append((upper, lower))
            limit, _ = plot_data.robust_limit(np.concatenate(values), q=99.5, headroom=1.15)
            ax.set_ylim(-limit, limit)
            cursor = ax.axvline(self.t_from, color="#555555", linewidth=1.0, zorder=4)
            cursor.set_animated(True)
            self.cursors.append(cursor)
            if k == 0:
                ax.legend(loc="upper right", fontsize=font * 0.75, framealpha=0.9, ncol=len(self.shared) + 1)

    # --- each frame ------------------------------------------------------------------------------

    def draw(self, t: float) -> np.ndarray:
        """The frame at simulated time ``t``: (height, width, 3) uint8.

        The static part (axes, labels, legends) is drawn once and copied; only what moves is
        drawn on it (matplotlib's blitting), a few ms a frame instead of a full draw."""
        if self.background is None:
            self.canvas.draw()
            self.background = self.canvas.copy_from_bbox(self.fig.bbox)
        self.canvas.restore_region(self.background)
        lead = self._lead(t)
        self._plane_at(t, lead)
        self._errors_at(t)
        self.clock.set_text(f"t = {min(t, max(r.t_end for r in self.shared)):.2f} s")
        for artist in self.plane_artists:
            self.plane.draw_artist(artist)
        for k, ax in enumerate(self.errors):
            for artist in (*self.error_lines[k].values(), *self.bound_lines[k], self.cursors[k]):
                ax.draw_artist(artist)
        for artist in self.texts:
            self.fig.draw_artist(artist)
        buf = np.asarray(self.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[: self.height, : self.width, :3])

    def _lead(self, t: float) -> RunRecord:
        """The run the view follows at ``t``: the first still going (the paper's law while it
        runs, the comparison law once the paper's has ended), else the longest."""
        for run in self.shared:
            if run.t_end >= t:
                return run
        return max(self.shared, key=lambda r: r.t_end)

    def _centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the view is centred over the window: (times, (k, 2) centres). The view
        stays put while the vehicle is within ``RECENTRE`` of its half-width from the
        centre, then is centred on it again: between those steps only what moves is redrawn
        (a steady picture to watch, and a GIF whose frames share most of their pixels)."""
        times = np.arange(self.t_from, self.t_to + CENTRE_STEP_S, CENTRE_STEP_S)
        centres = np.zeros((len(times), 2))
        centre: np.ndarray | None = None
        for k, t in enumerate(times):
            lead = self._lead(float(t))
            row = lead.rows[lead.index_at(float(t))]
            here = np.array([row[COL["x"]], row[COL["y"]]], dtype=np.float64)
            if not np.all(np.isfinite(here)):
                here = np.array([row[COL["x_d"]], row[COL["y_d"]]], dtype=np.float64)
            if centre is None or np.max(np.abs(here - centre)) > RECENTRE * self.half:
                centre = here
            centres[k] = centre
        return times, centres

    def centre_at(self, t: float) -> tuple[float, float]:
        k = min(len(self.centre_t) - 1, max(0, int(np.searchsorted(self.centre_t, t, side="right")) - 1))
        return float(self.centre_xy[k, 0]), float(self.centre_xy[k, 1])

    def _plane_at(self, t: float, lead: RunRecord) -> None:
        row = lead.rows[lead.index_at(t)]
        cx, cy = self.centre_at(t)
        h, step = self.half, self.grid_step
        gx = np.arange(math.ceil((cx - h) / step), math.floor((cx + h) / step) + 1) * step - cx
        gy = np.arange(math.ceil((cy - h) / step), math.floor((cy + h) / step) + 1) * step - cy
        seg_x = [v for g in gx for v in (g, g, np.nan)] + [v for _ in gy for v in (-h, h, np.nan)]
        seg_y = [v for _ in gx for v in (-h, h, np.nan)] + [v for g in gy for v in (g, g, np.nan)]
        self.grid.set_data(seg_x, seg_y)
        self.path.set_data(self.ref_xy[:, 0] - cx, self.ref_xy[:, 1] - cy)
        i0, i1 = np.searchsorted(self.ref_t, [t, t + AHEAD_S])
        part = self.ref_xy[max(0, i0 - 1) : i1 + 1]
        self.ahead.set_data(part[:, 0] - cx, part[:, 1] - cy)
        xd, yd = float(row[COL["x_d"]]) - cx, float(row[COL["y_d"]]) - cy
        self.ref_point.set_data([xd], [yd])
        (fx, fy), (sx, sy), c = geometry.funnel_box(row)
        if all(math.isfinite(v) for v in (fx, fy, sx, sy)):
            self.fill.set_bounds(fx - cx - sx / 2, fy - cy - sy / 2, sx, sy)
            self.fill.set_facecolor(rgb(geometry.closeness_color(c)))
            for patch, ((ex, ey), (wx, wy), ce) in zip(self.edges, geometry.funnel_edges(row, EDGE_M)):
                patch.set_bounds(ex - cx - wx / 2, ey - cy - wy / 2, wx, wy)
                patch.set_facecolor(rgb(geometry.closeness_color(ce)))
            ebar = {a: float(row[COL[f"ebar_{a}"]]) for a in ("x", "y", "psi")}
            elow = {a: float(row[COL[f"elow_{a}"]]) for a in ("x", "y", "psi")}
            self.label_x.set_position((xd + ebar["x"] + 0.3, yd))
            self.label_x.set_text("x " + wording.half_width_text(ebar["x"], elow["x"], "m"))
            self.label_y.set_position((xd, yd + ebar["y"] + 0.3))
            self.label_y.set_text("y " + wording.half_width_text(ebar["y"], elow["y"], "m"))
            self.label_psi.set_position((xd, yd - elow["y"] - 0.3))
            psi_text = wording.half_width_text(
                math.degrees(ebar["psi"]), math.degrees(elow["psi"]), "°", digits=0
            )
            self.label_psi.set_text("heading " + psi_text)
        c_psi = geometry.funnel_closeness(
            float(row[COL["e_psi"]]), float(row[COL["ebar_psi"]]), float(row[COL["elow_psi"]])
        )
        x, y = float(row[COL["x"]]) - cx, float(row[COL["y"]]) - cy
        for line, (_, a) in zip(self.rays, geometry.heading_rays(row, WEDGE_RADIUS)):
            line.set_data([x, x + WEDGE_RADIUS * math.cos(a)], [y, y + WEDGE_RADIUS * math.sin(a)])
            line.set_color(rgb(geometry.closeness_color(c_psi)))
        lost = None
        for run in self.shared:
            i = run.index_at(t)
            r = run.rows[i]
            stride = max(1, (i + 1) // TRAIL_POINTS)
            trail = run.rows[: i + 1 : stride]
            self.trails[run.law].set_data(trail[:, COL["x"]] - cx, trail[:, COL["y"]] - cy)
            px, py, psi = (float(r[COL[k]]) for k in ("x", "y", "psi"))
            if all(math.isfinite(v) for v in (px, py, psi)):
                px, py = px - cx, py - cy
                turn = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
                self.hulls[run.law].set_xy(self.outline @ turn.T + (px, py))
                self.headings[run.law].set_data(
                    [px + 1.5 * math.cos(psi), px + 4.0 * math.cos(psi)],
                    [py + 1.5 * math.sin(psi), py + 4.0 * math.sin(psi)],
                )
            if lost is None and run.lost and t >= run.t_end:
                lost = (run, px, py)
        self.lost_ring.set_visible(lost is not None)
        self.sentence.set_visible(lost is not None)
        if lost is not None:
            run, px, py = lost
            if math.isfinite(px) and math.isfinite(py):
                self.lost_ring.center = (px, py)
            self.sentence.set_text(wrap_label(run.plain_end(), SENTENCE_CHARS))

    def _errors_at(self, t: float) -> None:
        # the bounds: the same scenario's for every run drawn; the longest run's go furthest
        longest = max(self.shared, key=lambda r: r.t_end)
        upto = longest.rows[longest.index_at(self.t_from) : longest.index_at(t) + 1]
        for k, a in enumerate(("x", "y", "psi")):
            upper, lower = self.bound_lines[k]
            upper.set_data(upto[:, COL["t"]], upto[:, COL[f"ebar_{a}"]])
            lower.set_data(upto[:, COL["t"]], -upto[:, COL[f"elow_{a}"]])
            for run in self.shared:
                part = run.rows[run.index_at(self.t_from) : run.index_at(t) + 1]
                self.error_lines[k][run.law].set_data(part[:, COL["t"]], part[:, COL[f"e_{a}"]])
            self.cursors[k].set_xdata([t, t])

    def close(self) -> None:
        self.fig.clear()


def nice_step(v: float) -> float:
    """1, 2 or 5 times a power of ten, the nearest at or above ``v``."""
    p = 10 ** math.floor(math.log10(max(v, 1e-9)))
    step: float = next(m * p for m in (1, 2, 5, 10) if m * p >= v - 1e-12)
    return step
