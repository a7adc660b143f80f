"""The plot panels of one tab (viser's uPlot): errors in their funnels, inputs, estimates,
and for engineers (expert mode) signals of their choice, the whole run, a full-rate window.

Each panel shows a rolling window of simulated time ending "now" (or at the replay's
timeline position), thinned to at most ``MAX_POINTS`` rows, and is sent at most at the
session's update rate. Every panel draws the comparison law beside the paper's law when
Compare runs both, an overlaid stored run dashed, and (expert mode) vertical markers at the
run's gain changes, pauses and speed changes. A law of the pair that ended while the other
goes on is held at its last value (viser 1.1's uPlot draws no gaps, see ``_drawable``), so
every panel's legend says it ended, and when, and the marker panels draw a "run ended" line
there (:func:`ended_label`, ``Layers.ended``); once its end has left a panel's window, nothing
of it is left to draw there, and its series is hidden (``Layers.gone``: listed, dimmed, in
the legend). The data of a panel is a pure function of the
rows (:func:`panel_data`, tested alone); the arithmetic behind it is in :mod:`web.signals`.

viser 1.1's uPlot panel stops taking data once an option other than its data changes after
creation, so a panel whose series change (Compare, an overlay, another signal, expert
mode) is built again in its place (``_build``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser
from viser import uplot

from web import plot_data, signals, wording
from web.bridge import Bridge
from web.columns import COL
from web.runs import Runs
from web.signals import ENDED, MARKER_KINDS, MARKER_STROKES, TRACK

WINDOW_S = 60.0  # rolling window of the plots, simulated seconds
MAX_POINTS = 600
FULL_BUCKETS = 400  # the full-run view: min and max of each of this many runs of rows
FULL_EVERY_S = 5.0  # the full-run view, while a run goes on, is redrawn this often (wall s)
TRACK_POINTS = 1500  # the x-y track: the whole path so far, evenly thinned
OVERLAY_ROWS = 20_000  # an overlaid stored run: at most this many of its rows
# viser 1.1's uPlot panel draws a chart created without rows without its x axis, and keeps
# it so; and a series of NaN only stops it drawing: the empty state is t in (0, 1) with
# each series one point (NaN, then 0), so no line is drawn (a segment (0, 0)-(1, 1) read
# as data: the "placeholder diagonal")
PLACEHOLDER_T = np.array([0.0, 1.0])
PLACEHOLDER_Y = np.array([np.nan, 0.0])


def placeholder(n_series: int) -> tuple[np.ndarray, ...]:
    """The data of an empty plot of ``n_series`` series (its time axis first)."""
    return (PLACEHOLDER_T,) + (PLACEHOLDER_Y,) * (n_series - 1)


X_NOT_TIME = {"x": {"time": False}}
LAW_STROKES = {"ppc": "#1e6ee6", "com": "#e67814"}
COMPARE_STROKES = ("#e67814", "#a0522d", "#c8a000")  # the comparison law's 1st, 2nd, 3rd trace
BOUND_STROKE = "#d03030"
OVERLAY_DASH = (5, 4)
Y_AXIS_PX = 64  # room for "-1,000,000" at uPlot's default font


FUNNEL_UNITS = {"x": "m", "y": "m", "psi": "rad"}

#: the picked panels of the Signals tab (expert mode) and what each shows first
PICKED_DEFAULTS = ("u (m/s)", "r (rad/s)", TRACK)
FULL_DEFAULT = "e_y (m)"

EXPERT_CAPTION = (
    "Pick a signal for each panel. Orange: the comparison law (Compare); dashed: the stored "
    "run overlaid (History tab). Vertical lines: green a gain change, grey a pause or "
    "resume, violet a speed change, red where a law's run ended while the other goes on "
    "(its line is then held at its last value: its legend says so)."
)
FULL_CAPTION = (
    "The whole run so far: the minimum and maximum of each of {b} slices are kept, so no "
    "peak is lost. Drag across it to zoom, double-click to zoom out. While the run goes on "
    "it is redrawn every {s:g} s (which resets the zoom) unless 'Hold' is ticked."
)


def _axes(y_label: str) -> tuple[uplot.Axis, uplot.Axis]:
    return ({"label": "t (s)"}, {"label": y_label, "size": Y_AXIS_PX})


#: width / height of a plot; in the plot panel's PANEL_WIDTH_PX this keeps the three funnel
#: plots, their titles and legends within an 800 px high window
FUNNEL_ASPECT = 2.6
SIGNAL_ASPECT = 2.2
TRACK_ASPECT = 1.4


@dataclass(frozen=True)
class Trace:
    """One recorded column drawn on a panel, with its legend label and colour."""

    col: str
    label: str
    stroke: str


@dataclass
class Panel:
    """What one uPlot panel shows; ``handle``: the plot as built now (None before)."""

    key: str
    title: str
    y_label: str
    traces: tuple[Trace, ...]
    aspect: float = SIGNAL_ASPECT
    funnel: str | None = None  # "x", "y" or "psi": the bounds of that error are drawn too
    clip: bool = False  # a start-up spike is drawn clipped (and the note says so)
    track: bool = False  # the x-y track: y against x instead of signals against t
    markers: bool = True  # draws the run's events when the panel has them (expert mode)
    windowed: bool = True  # draws the rolling window (not the whole run, nor a window read)
    visible: bool = True
    container: Any = None
    handle: Any = None
    order: float | None = None
    note: Any = None
    x_range: tuple[float, float] | None = None  # the track's fixed ranges (see _build)
    y_range: tuple[float, float] | None = None


@dataclass
class Layers:
    """What every panel draws besides the run: which of them are on, with their names."""

    comparing: bool = False
    overlay: np.ndarray | None = None  # rows of the stored run overlaid
    overlay_label: str = ""
    markers: bool = False  # expert mode
    #: the laws of the pair drawn past their end ("ppc", "com") -> end time (s): their
    #: legend labels say so (web.signals.ended_laws)
    ended: dict[str, float] = field(default_factory=dict)
    #: of those, the laws whose end is before the rolling window's start: not drawn there
    #: (uPlot's ``show: false``; the legend lists them dimmed), as nothing of them is left
    gone: frozenset[str] = frozenset()


def ended_label(label: str, law: str, t_end: float, plain: bool = False) -> str:
    """The legend label of a law's series drawn past its end (held at its last value):
    ``e_x, paper (32), ended at 24.3 s``; ``plain`` (demo mode): ``e_x, the new controller,
    stopped at 24 s``."""
    if plain:
        return f"{label}, {wording.PLAIN_LAW_NAMES.get(law, law)}, stopped at {t_end:.0f} s"
    return f"{label}, {wording.LAW_NAMES.get(law, law)}, ended at {t_end:.1f} s"


def marker_kinds(layers: Layers) -> tuple[str, ...]:
    """The marker series of a panel that draws markers: the run's events', and "run ended"
    while a law of the pair is drawn past its end."""
    return tuple(MARKER_KINDS) + ((ENDED,) if layers.ended else ())


@dataclass
class Frame:
    """The latest data the session handed over (kept to redraw a panel when it changes)."""

    rows: np.ndarray
    other: np.ndarray | None = None
    events: Sequence[dict[str, Any]] = ()
    run_ids: Sequence[str] = ()
    final: bool = False
    t_now: float | None = None  # the run's time now (events may be past its last row)
    extra: dict[str, Any] = field(default_factory=dict)


def picked_panel(key: str, label: str) -> Panel:
    """A Signals-tab panel showing the picker's choice ``label`` (a column, or the track)."""
    name = signals.signal_from_label(label)
    if name == TRACK:
        return Panel(key, "y against x: vehicle and reference", "y (m)", (), TRACK_ASPECT, track=True)
    return Panel(
        key, signals.signal_label(name), signals.signal_label(name), (Trace(name, name, LAW_STROKES["ppc"]),)
    )


def series_of(panel: Panel, layers: Layers) -> tuple[uplot.Series, ...]:
    """The uPlot series of a panel (x first), in the order ``panel_data`` fills them."""
    if panel.track:
        out: list[uplot.Series] = [
            {"label": "x (m)"},
            {"label": "vehicle", "stroke": LAW_STROKES["ppc"], "width": 1.5, "points": {"show": False}},
            {
                "label": "reference",
                "stroke": "#c0308a",
                "dash": (2, 3),
                "width": 1,
                "points": {"show": False},
            },
        ]
        if layers.comparing:
            out.append(
                {
                    "label": f"vehicle, {wording.LAW_NAMES['com']}",
                    "stroke": LAW_STROKES["com"],
                    "width": 1.5,
                    "points": {"show": False},
                }
            )
        if layers.overlay is not None:
            out.append(
                {
                    "label": f"vehicle, {layers.overlay_label}",
                    "stroke": LAW_STROKES["ppc"],
                    "dash": OVERLAY_DASH,
                    "width": 1.5,
                    "points": {"show": False},
                }
            )
        return tuple(out)
    width = 2 if panel.funnel else 1.5
    plain = not layers.markers  # demo mode

    def named(label: str, law: str, with_law: str) -> uplot.Series:
        t_end = layers.ended.get(law)
        if t_end is None:
            return {"label": with_law}
        entry: uplot.Series = {"label": ended_label(label, law, t_end, plain)}
        if panel.windowed and law in layers.gone:
            entry["show"] = False
        return entry

    out = [{"label": "t (s)"}]
    out += [{**named(tr.label, "ppc", tr.label), "stroke": tr.stroke, "width": width} for tr in panel.traces]
    if panel.funnel:
        out += [
            {"label": "upper bound", "stroke": BOUND_STROKE, "dash": (6, 4), "width": 1},
            {"label": "lower bound", "stroke": BOUND_STROKE, "dash": (6, 4), "width": 1},
        ]
    if layers.comparing:
        out += [
            {
                **named(tr.label, "com", f"{tr.label}, {wording.LAW_NAMES['com']}"),
                "stroke": COMPARE_STROKES[i % 3],
                "width": 1.5,
            }
            for i, tr in enumerate(panel.traces)
        ]
    if layers.overlay is not None:
        out += [
            {
                "label": f"{tr.label}, {layers.overlay_label}",
                "stroke": tr.stroke,
                "dash": OVERLAY_DASH,
                "width": 1.5,
                "points": {"show": False},
            }
            for tr in panel.traces
        ]
    if layers.markers and panel.markers:
        out += [
            {
                "label": kind,
                "stroke": MARKER_STROKES[kind],
                "width": 2,
                "scale": "marker",
                "points": {"show": False},
            }
            for kind in marker_kinds(layers)
        ]
    return tuple(out)


def _drawable(s: np.ndarray, fallback: float) -> np.ndarray:
    """A series viser 1.1's uPlot draws: one that starts or ends with NaN leaves the chart
    without a y range (nothing is drawn), so NaN at its ends take the nearest finite value
    (and a series of only NaN is ``fallback`` throughout). NaN inside are stepped over."""
    s = plot_data.finite(s)
    ok = np.flatnonzero(np.isfinite(s))
    if len(ok) == len(s):
        return s
    if not len(ok):
        return np.full(len(s), fallback)
    s = s.copy()
    s[: ok[0]] = s[ok[0]]
    s[ok[-1] + 1 :] = s[ok[-1]]
    return s


def panel_data(
    panel: Panel,
    layers: Layers,
    rows: np.ndarray,
    other: np.ndarray | None = None,
    events: Sequence[dict[str, Any]] = (),
    t_now: float | None = None,
) -> tuple[tuple[np.ndarray, ...], str]:
    """The data of a time panel for ``rows`` (already the window to draw, in time order),
    in the order of :func:`series_of`, and the panel's note (a clipped peak, or "").

    ``other``: the comparison law's rows, drawn at ``rows``' times (the paper's law's
    own values until it has rows: a series of NaN stops the chart); the overlay of
    ``layers`` likewise, where it has data."""
    f = plot_data.finite
    t = f(rows[:, COL["t"]])
    live = [f(rows[:, COL[tr.col]]) for tr in panel.traces]
    cols = list(live)
    if panel.funnel:
        a = panel.funnel
        cols += [f(rows[:, COL[f"ebar_{a}"]]), f(-rows[:, COL[f"elow_{a}"]])]
    if layers.comparing:
        has_other = other is not None and len(other) > 0
        cols += [
            signals.aligned(t, other, tr.col) if has_other else mine for tr, mine in zip(panel.traces, live)
        ]
    if layers.overlay is not None:
        # past the stored run's end it hides under the live trace (same colour, dashed)
        cols += [signals.aligned(t, layers.overlay, tr.col, mine) for tr, mine in zip(panel.traces, live)]
    note = ""
    if panel.clip and live:
        mine = np.column_stack(live)
        t_end = layers.ended.get("ppc")
        if t_end is not None and layers.comparing:
            # past the paper's law's end its values are held, not its own: the range there
            # is the comparison law's (else it is clipped to the held value)
            k = len(live) + (2 if panel.funnel else 0)
            mine = np.where((t > t_end)[:, None], np.column_stack(cols[k : k + len(live)]), mine)
        limit, peak = plot_data.robust_limit(mine)
        note = f"_Peaks up to {peak:.3g} are drawn at ±{limit:.3g}._" if peak > limit else ""
        cols = [np.clip(c, -limit, limit) for c in cols]
    fallback = float(live[0][-1]) if live and len(live[0]) and np.isfinite(live[0][-1]) else 0.0
    cols = [_drawable(c, fallback) for c in cols]
    if not (layers.markers and panel.markers):
        return (t, *cols), note
    marks = [signals.event_times(events, kind) for kind in MARKER_KINDS]
    if layers.ended:
        marks.append(sorted(layers.ended.values()))
    x, cols, marker_series = signals.with_markers(t, cols, marks, t_now)
    return (f(x), *(f(c) for c in cols), *marker_series), note


def track_data(
    layers: Layers, rows: np.ndarray, other: np.ndarray | None = None
) -> tuple[tuple[np.ndarray, ...], tuple[float, float], tuple[float, float]]:
    """The x-y track panel's data (x first, in the order of :func:`series_of`) and the x
    and y ranges it spans: the vehicle's whole path so far, the reference's, the
    comparison law's vehicle and the overlaid run's vehicle, each thinned to
    ``TRACK_POINTS``, each in its own block of rows (NaN elsewhere)."""
    from sim_core.sampling import thin_rows

    def path(r: np.ndarray | None, xc: str, yc: str) -> tuple[np.ndarray, np.ndarray]:
        if r is None or not len(r):
            return np.zeros(0), np.zeros(0)
        r = thin_rows(r, TRACK_POINTS)
        return r[:, COL[xc]], r[:, COL[yc]]

    paths = [path(rows, "x", "y"), path(rows, "x_d", "y_d")]
    if layers.comparing:
        paths.append(path(other, "x", "y"))
    if layers.overlay is not None:
        paths.append(path(layers.overlay, "x", "y"))
    x, series = signals.xy_paths(paths)
    return (
        (plot_data.finite(x), *(plot_data.finite(s) for s in series)),
        signals.span([x]),
        signals.span(series),
    )


def _within(span: tuple[float, float], box: tuple[float, float] | None) -> bool:
    return box is not None and box[0] < span[0] and span[1] < box[1]


def _padded(span: tuple[float, float]) -> tuple[float, float]:
    """A fixed range around ``span`` with a quarter of its width (at least 1 m) spare."""
    pad = 0.25 * max(span[1] - span[0], 1.0)
    return span[0] - pad, span[1] + pad


#: a handle shown in expert mode only (``PlotPanel.set_expert``)
ExpertOnly = viser.GuiFolderHandle | viser.GuiMarkdownHandle | viser.GuiDropdownHandle[str]


class PlotPanel:
    """The funnel plots (``funnels``: e_x, e_y, e_psi, the ones a run is watched by) and the
    other signals (``signals``: picked panels, the full run and a full-rate window in
    expert mode; inputs, estimates, Nussbaum gain always), each built inside its own
    container (a tab of the plot panel)."""

    def __init__(self, gui: viser.GuiApi, funnels: viser.GuiTabHandle, signals_tab: viser.GuiTabHandle):
        self.gui, self.funnels, self.signals_tab = gui, funnels, signals_tab
        self.layers = Layers()
        self.panels: dict[str, Panel] = {}
        self.plots: dict[str, viser.GuiUplotHandle] = {}  # key -> uPlot handle, as built now
        self.notes: dict[str, viser.GuiMarkdownHandle] = {}
        self.frame: Frame | None = None
        self.runs: Any = None  # web.runs.Runs, once connected (full-rate reads, overlays)
        self.bridge: Any = None  # web.bridge.Bridge, once connected
        self._full_drawn = 0.0  # when the full-run view was last drawn (monotonic s)
        self._overlay_runs: dict[str, str] = {}  # overlay dropdown label -> run id
        self.expert: list[ExpertOnly] = []  # the handles shown in expert mode only

        for axis, unit in FUNNEL_UNITS.items():
            e = f"e_{axis}"
            with funnels:
                self._add(
                    Panel(
                        e,
                        f"{e} ({unit}) in its funnel",
                        f"{e} ({unit})",
                        (Trace(e, e, LAW_STROKES["ppc"]),),
                        FUNNEL_ASPECT,
                        funnel=axis,
                        # no markers: their three legend entries would push the third funnel
                        # plot out of an 800 px window (the Signals tab has them)
                        markers=False,
                        container=funnels,
                    )
                )

        with signals_tab:
            self.expert.append(gui.add_markdown(EXPERT_CAPTION, visible=False))
            self.pickers: list[viser.GuiDropdownHandle[str]] = []
            for i, label in enumerate(PICKED_DEFAULTS):
                key = f"pick{i + 1}"
                pick = gui.add_dropdown(
                    f"Panel {i + 1}", signals.signal_options(), initial_value=label, visible=False
                )
                self.pickers.append(pick)
                self.expert.append(pick)
                panel = picked_panel(key, label)
                panel.visible = False
                self._add(panel, container=signals_tab)
            self._build_full_run(gui)
            self._build_full_rate(gui)
            self._add(
                Panel(
                    "tau",
                    "tau_u (N), tau_r (N m)",
                    "N, N m",
                    (Trace("tau_u", "tau_u", "#1e6ee6"), Trace("tau_r", "tau_r", "#20a050")),
                    clip=True,
                ),
                container=signals_tab,
            )
            self.notes["tau"] = gui.add_markdown("")
            self._add(
                Panel(
                    "est",
                    "Theta_hat, m11_hat (kg), m33_hat (kg m^2)",
                    "estimate",
                    (
                        Trace("theta_hat", "theta_hat", "#8030c0"),
                        Trace("m11_hat", "m11_hat", "#1e6ee6"),
                        Trace("m33_hat", "m33_hat", "#20a050"),
                    ),
                    clip=True,
                ),
                container=signals_tab,
            )
            self.notes["est"] = gui.add_markdown("")
            self._add(
                Panel(
                    "nuss",
                    "N(chi2) and chi2 (Nussbaum gain)",
                    "",
                    (Trace("N2", "N(chi2)", "#c03030"), Trace("chi2", "chi2", "#606060")),
                ),
                container=signals_tab,
            )
        for key in ("tau", "est"):
            self.panels[key].note = self.notes[key]

    # --- building ------------------------------------------------------------------------

    def _build_full_run(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Full run (zoom and pan)", visible=False) as folder:
            self.expert.append(folder)
            self.full_pick = gui.add_dropdown(
                "Full-run signal",
                tuple(o for o in signals.signal_options() if o != TRACK),
                initial_value=FULL_DEFAULT,
            )
            self.full_hold = gui.add_checkbox(
                "Hold", False, hint="keep the zoom: do not redraw while the run goes on"
            )
            self.full_refresh = gui.add_button("Redraw full run", icon=viser.Icon.REFRESH)
            self.full_caption = gui.add_markdown(FULL_CAPTION.format(b=FULL_BUCKETS, s=FULL_EVERY_S))
            self._add(self._full_panel(self.full_pick.value), container=folder)

    def _full_panel(self, label: str) -> Panel:
        p = picked_panel("full", label)
        p.title = f"whole run: {p.title}"
        p.windowed = False
        return p

    def _build_full_rate(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Full rate from storage", visible=False) as folder:
            self.expert.append(folder)
            self.rate_t0 = gui.add_number("From t (s)", 0.0, min=0.0, step=0.1)
            self.rate_t1 = gui.add_number("To t (s)", 2.0, min=0.0, step=0.1)
            self.rate_btn = gui.add_button(
                "Read at full rate",
                icon=viser.Icon.ZOOM_IN,
                hint="every recorded row of the window, from storage",
            )
            self.rate_caption = gui.add_markdown("Every stored row of a window of the Full-run signal.")
            self._add(self._rate_panel(), container=folder)

    def _rate_panel(self) -> Panel:
        p = picked_panel("rate", self.full_pick.value)
        p.title = f"full rate: {p.title}"
        p.windowed = False
        return p

    def add_overlay_controls(self, container: viser.GuiTabHandle) -> None:
        """The overlay's choice of a stored run, inside ``container`` (the History tab)."""
        gui = self.gui
        with container, gui.add_folder("Overlay a stored run", visible=self.layers.markers) as folder:
            self.expert.append(folder)
            self.overlay_pick = gui.add_dropdown("Run to overlay", ("(press List runs)",))
            self.overlay_list = gui.add_button("List runs", icon=viser.Icon.LIST)
            self.overlay_btn = gui.add_button("Overlay", icon=viser.Icon.LAYERS_INTERSECT)
            self.overlay_clear = gui.add_button("Clear overlay", icon=viser.Icon.X)
            self.overlay_md = gui.add_markdown("Its traces are drawn dashed on every panel.")

    def connect(self, runs: Runs, bridge: Bridge) -> None:
        """The tab's ``web.runs.Runs`` (the overlay and the full-rate window read stored
        runs) and its ``web.bridge.Bridge``: every callback of these panels runs on the
        service's event loop, as the rest of the tab does (no locks)."""
        self.runs, self.bridge = runs, bridge
        on, spawn = bridge.handler, bridge.spawn
        for i, pick in enumerate(self.pickers):

            def picked(key: str = f"pick{i + 1}", pick: viser.GuiDropdownHandle[str] = pick) -> None:
                self._picked(key, pick.value)

            pick.on_update(on(picked))
        self.full_pick.on_update(on(self._full_picked))
        self.full_refresh.on_click(on(self._draw_full))
        self.rate_btn.on_click(on(self._read_full_rate))
        if hasattr(self, "overlay_btn"):
            self.overlay_list.on_click(lambda _: spawn(self._list_overlay_runs()))
            self.overlay_btn.on_click(lambda _: spawn(self._load_overlay()))
            self.overlay_clear.on_click(on(lambda: self.set_overlay(None)))

    def _add(self, panel: Panel, container: Any = None) -> None:
        """A new panel, built in the container being filled (a ``with`` block of the
        caller's: viser enters a handle once at a time); rebuilt later in ``container``."""
        panel.container = container if container is not None else panel.container
        self.panels[panel.key] = panel
        self._build(panel, enter=False)

    def _build(self, panel: Panel, enter: bool = True) -> None:
        """(Re)build one panel's plot in its place, empty."""
        old = panel.handle
        if old is not None:
            old.remove()
        series = series_of(panel, self.layers)
        scales: dict[str, uplot.Scale] = {"x": {"time": False}}
        cursor: uplot.Cursor | None = None
        if panel.track:
            # uPlot's aligned mode takes x ascending; a path is not. With a fixed x range
            # that holds every x, uPlot draws all rows in their order (its search for the
            # visible rows ends at the first and the last); with a fixed y range too, the
            # NaN around each path's block draw nothing. No drag-zoom on it
            (x0, x1), (y0, y1) = panel.x_range or (0.0, 1.0), panel.y_range or (0.0, 1.0)
            scales = {
                "x": {"time": False, "auto": False, "range": [x0, x1]},
                "y": {"auto": False, "range": [y0, y1]},
            }
            cursor = {"drag": {"x": False, "y": False}}
        elif self.layers.markers and panel.markers:
            scales["marker"] = {"auto": False, "range": [0, 1]}
        with panel.container if enter else contextlib.nullcontext():
            panel.handle = self.gui.add_uplot(
                placeholder(len(series)),
                series,
                title=panel.title,
                aspect=panel.aspect,
                scales=scales,
                axes=({"label": "x (m)"}, {"label": panel.y_label, "size": Y_AXIS_PX})
                if panel.track
                else _axes(panel.y_label),
                cursor=cursor,
                order=panel.order,
                visible=panel.visible,
            )
        if panel.order is None:
            panel.order = panel.handle.order
        self.plots[panel.key] = panel.handle

    def _rebuild_all(self) -> None:
        for panel in self.panels.values():
            self._build(panel)
        self._redraw()

    # --- what the panels show ----------------------------------------------------------------

    @property
    def comparing(self) -> bool:
        return self.layers.comparing

    def set_expert(self, on: bool) -> None:
        """Expert mode: the picked panels, the full-run and full-rate views, the overlay's
        controls and the markers. Demo mode keeps the funnels and the fixed panels."""
        for h in self.expert:
            h.visible = on
        for key in ("pick1", "pick2", "pick3"):
            self.panels[key].visible = self.panels[key].handle.visible = on
        if on != self.layers.markers:
            self.layers.markers = on
            self._rebuild_all()

    def clear(self) -> None:
        """Empty panels for a new run: nothing has ended in it (nor is compared, yet)."""
        self.frame = None
        for h in self.plots.values():
            h.data = placeholder(len(h.data))
        if self.layers.ended:
            self.layers.ended, self.layers.gone = {}, frozenset()
            if not self.layers.comparing:  # (else compare(False) rebuilds them)
                self._rebuild_all()
        self.compare(False)
        for note in self.notes.values():
            note.content = ""

    def compare(self, on: bool) -> None:
        """Show (or hide) the comparison law's traces beside the paper's law's, on every panel."""
        if on == self.layers.comparing:
            return
        self.layers.comparing = on
        self._rebuild_all()

    def set_overlay(self, rows: np.ndarray | None, label: str = "") -> None:
        """Draw a stored run's ``rows`` dashed on every panel (None: no overlay)."""
        if rows is None and self.layers.overlay is None:
            return
        self.layers.overlay = rows
        self.layers.overlay_label = label
        self._rebuild_all()

    def update(
        self,
        rows: np.ndarray,
        other: np.ndarray | None = None,
        *,
        events: Sequence[dict[str, Any]] = (),
        run_ids: Sequence[str] = (),
        final: bool = False,
        t_now: float | None = None,
        ended: dict[str, float] | None = None,
    ) -> None:
        """Draw the window ending at the last of ``rows`` (the paper's law, or the one law),
        or of ``other`` where the paper's law has ended and the comparison law goes on;
        ``other``: the comparison law's rows, drawn on every panel at the same times;
        ``events``: the run's events (markers); ``run_ids``: the runs' ids (the full-rate
        read); ``final``: the run has ended (the full-run view is drawn); ``t_now``: the
        run's time now (a pause's marker may be past the last row); ``ended``: the laws
        drawn past their end (law -> end time, s; see ``Layers.ended``): a change rebuilds
        every panel (viser 1.1's uPlot takes no new labels, see the module's docstring)."""
        if not len(rows):
            return
        ended = dict(ended or {})
        base = signals.carried_on(rows, other) if self.layers.comparing else rows
        t0 = base[-1, COL["t"]] - WINDOW_S  # the rolling window's start (plot_data.rolling_window)
        gone = frozenset(law for law, t_end in ended.items() if t_end < t0)
        if ended != self.layers.ended or gone != self.layers.gone:
            self.layers.ended, self.layers.gone = ended, gone
            for panel in self.panels.values():
                self._build(panel)
        self.frame = Frame(base, other, list(events), tuple(run_ids), final, t_now)
        self._redraw()

    def _redraw(self) -> None:
        fr = self.frame
        if fr is None:
            return
        r = fr.rows[plot_data.rolling_window(fr.rows[:, COL["t"]], WINDOW_S, MAX_POINTS)]
        for key, panel in self.panels.items():
            if key in ("full", "rate"):
                continue
            if key.startswith("pick") and not self.layers.markers:
                continue  # expert panels: not drawn in demo mode
            self._draw(panel, fr.rows if panel.track else r, fr.other, fr.events, fr.t_now)
        now = time.monotonic()
        if self.layers.markers and (
            fr.final or (not self.full_hold.value and now - self._full_drawn >= FULL_EVERY_S)
        ):
            self._draw_full()

    def _draw(
        self,
        panel: Panel,
        rows: np.ndarray,
        other: np.ndarray | None,
        events: Sequence[dict[str, Any]],
        t_now: float | None = None,
    ) -> None:
        if panel.track:
            data, xs, ys = track_data(self.layers, rows, other)
            if not (_within(xs, panel.x_range) and _within(ys, panel.y_range)):
                # outgrew its fixed ranges: ranges with room to grow, built again
                panel.x_range, panel.y_range = _padded(xs), _padded(ys)
                self._build(panel)
            panel.handle.data = data
            return
        data, note = panel_data(panel, self.layers, rows, other, events, t_now)
        panel.handle.data = data
        if panel.note is not None and panel.note.content != note:
            panel.note.content = note

    def _draw_full(self) -> None:
        fr = self.frame
        if fr is None:
            return
        self._full_drawn = time.monotonic()
        panel = self.panels["full"]
        cols = fr.rows[:, [COL[tr.col] for tr in panel.traces]]
        idx = signals.minmax_indices(cols, FULL_BUCKETS)
        self._draw(panel, fr.rows[idx], fr.other, fr.events, fr.t_now)

    # --- callbacks (viser's threads) -----------------------------------------------------------

    def _picked(self, key: str, label: str) -> None:
        old = self.panels[key]
        new = picked_panel(key, label)
        new.container, new.order, new.handle = old.container, old.order, old.handle
        new.visible = old.visible
        self.panels[key] = new
        self._build(new)
        self._redraw()

    def _full_picked(self) -> None:
        makers: tuple[tuple[str, Callable[[], Panel]], ...] = (
            ("full", lambda: self._full_panel(self.full_pick.value)),
            ("rate", self._rate_panel),
        )
        for key, make in makers:
            old, new = self.panels[key], make()
            new.container, new.order, new.handle = old.container, old.order, old.handle
            self.panels[key] = new
            self._build(new)
        self.rate_caption.content = "Press **Read at full rate** for the new signal."
        self._draw_full()

    def _read_full_rate(self) -> None:
        fr = self.frame
        if fr is None or not fr.run_ids:
            self.rate_caption.content = "Run (or open) a run first."
            return
        self.bridge.spawn(
            self._full_rate(list(fr.run_ids), float(self.rate_t0.value), float(self.rate_t1.value))
        )

    async def _full_rate(self, run_ids: list[str], t0: float, t1: float) -> None:
        """The window t0..t1 of the tab's run (and its comparison run) at full rate."""
        got = [await self.runs.window(rid, t0, t1) for rid in run_ids[:2]]
        main = got[0]
        self.rate_caption.content = main.caption()
        if not len(main.rows):
            return
        other = got[1].rows if len(got) > 1 else None
        fr = self.frame
        self._draw(self.panels["rate"], main.rows, other, fr.events if fr else ())

    async def _list_overlay_runs(self) -> None:
        page = await self.runs.list_runs(0, 30)
        ended = [r for r in page.data if not r.live]
        self._overlay_runs = {wording.run_label(r): r.id for r in ended}
        self.overlay_pick.options = tuple(self._overlay_runs) or ("(no ended runs yet)",)
        self.overlay_md.content = f"{len(ended)} ended run(s) to choose from."

    async def _load_overlay(self) -> None:
        run_id = self._overlay_runs.get(self.overlay_pick.value)
        if run_id is None:
            self.overlay_md.content = "Press **List runs** and choose a run first."
            return
        run, rows = await self.runs.series(run_id, keep=OVERLAY_ROWS)
        if not len(rows):
            self.overlay_md.content = f"Run `{run_id}` recorded no rows."
            return
        label = f"stored {run_id[:8]}"
        self.set_overlay(rows, label)
        self.overlay_md.content = (
            f"Overlaid, dashed: run `{run_id}` ({wording.scenario_label(run.scenario)}, "
            f"{wording.LAW_NAMES.get(run.law, run.law)}), {len(rows):,} rows."
        )


class SpeedReadout:
    """The speed a run actually plays at (simulated s per wall s, from its frames) against
    the requested speed: a line of text the session places under its speed control."""

    def __init__(self, gui: viser.GuiApi, every_s: float = 0.5):
        self.md = gui.add_markdown("")
        self.meter = signals.SpeedMeter()
        self.every_s = every_s
        self._shown = 0.0
        self._asked: float | str | None = None  # the speed asked of the frames last shown

    def frame(self, t_sim: float, requested: float | str | None, busy: bool = False) -> None:
        """A frame of the tab's run reached ``t_sim`` (s); ``busy``: the server said it could
        not keep the run's speed. The text is redrawn at most every ``every_s`` seconds."""
        now = time.monotonic()
        self.meter.frame(now, t_sim)
        self._asked = requested
        if now - self._shown >= self.every_s:
            self._shown = now
            text = signals.speed_text(self.meter.speed(), requested, busy)
            if self.md.content != text:
                self.md.content = text

    def ended(self, next_label: str) -> None:
        """The tab's runs have ended; ``next_label``: what the Speed box says the next starts at."""
        if self._asked is not None:
            self.md.content = signals.played_text(self.meter.speed(), self._asked, next_label)

    def clear(self) -> None:
        self.meter.reset()
        self._asked = None
        self.md.content = ""
