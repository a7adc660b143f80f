"""The plot panels of one tab (viser's uPlot): errors in their funnels, inputs, estimates.

Each panel shows a rolling window of simulated time ending "now" (or at the replay's
timeline position), thinned to at most ``MAX_POINTS`` rows, and is sent at most at the
session's update rate.
"""

from __future__ import annotations

import numpy as np

from web import view
from web.view import COL

WINDOW_S = 60.0  # rolling window of the plots, simulated seconds
MAX_POINTS = 600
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
BOUND_STROKE = "#d03030"
Y_AXIS_PX = 64  # room for "-1,000,000" at uPlot's default font


FUNNEL_UNITS = {"x": "m", "y": "m", "psi": "rad"}


def _axes(y_label: str) -> tuple[dict, dict]:
    return ({"label": "t (s)"}, {"label": y_label, "size": Y_AXIS_PX})


#: width / height of a plot; in the plot panel's PANEL_WIDTH_PX this keeps the three funnel
#: plots, their titles and legends within an 800 px high window
FUNNEL_ASPECT = 2.6
SIGNAL_ASPECT = 2.2


class PlotPanel:
    """The funnel plots (``funnels``: e_x, e_y, e_psi, the ones a run is watched by) and the
    other signals (``signals``: inputs, estimates, Nussbaum gain), each built inside its own
    container (a tab of the plot panel)."""

    def __init__(self, gui, funnels, signals):
        self.plots: dict = {}

        self.gui, self.funnels = gui, funnels
        self.comparing = False
        self._order: dict[str, float] = {}
        for axis in FUNNEL_UNITS:
            self._bounded(axis)

        def lines(key, title, y_label, names, colours):
            series = ({"label": "t (s)"},) + tuple(
                {"label": n, "stroke": c, "width": 1.5} for n, c in zip(names, colours)
            )
            self.plots[key] = gui.add_uplot(
                placeholder(len(names) + 1),
                series,
                title=title,
                aspect=SIGNAL_ASPECT,
                scales=X_NOT_TIME,
                axes=_axes(y_label),
            )

        # panels drawn clipped when a start-up spike would flatten the rest: a note under each
        self.notes = {}
        with signals:
            lines("tau", "tau_u (N), tau_r (N m)", "N, N m", ("tau_u", "tau_r"), ("#1e6ee6", "#20a050"))
            self.notes["tau"] = gui.add_markdown("")
            lines(
                "est",
                "Theta_hat, m11_hat (kg), m33_hat (kg m^2)",
                "estimate",
                ("theta_hat", "m11_hat", "m33_hat"),
                ("#8030c0", "#1e6ee6", "#20a050"),
            )
            self.notes["est"] = gui.add_markdown("")
            lines("nuss", "N(chi2) and chi2 (Nussbaum gain)", "", ("N(chi2)", "chi2"), ("#c03030", "#606060"))

    def _bounded(self, axis: str) -> None:
        """The plot of e_axis between its bounds, with the comparison law's e_axis when
        comparing. Built again when that changes: a series hidden with uPlot's ``show``
        still has its legend entry (the phantom "e_x (51)" with Compare off)."""
        e, unit = f"e_{axis}", FUNNEL_UNITS[axis]
        series: tuple = (
            {"label": "t (s)"},
            {"label": e, "stroke": LAW_STROKES["ppc"], "width": 2},
            {"label": "upper bound", "stroke": BOUND_STROKE, "dash": [6, 4], "width": 1},
            {"label": "lower bound", "stroke": BOUND_STROKE, "dash": [6, 4], "width": 1},
        )
        if self.comparing:
            other = {"label": f"{e}, {view.LAW_NAMES['com']}", "stroke": LAW_STROKES["com"], "width": 1.5}
            series = series + (other,)
        old = self.plots.pop(e, None)
        if old is not None:
            old.remove()
        with self.funnels:
            h = self.gui.add_uplot(
                placeholder(len(series)),
                series,
                title=f"{e} ({unit}) in its funnel",
                aspect=FUNNEL_ASPECT,
                scales=X_NOT_TIME,
                axes=_axes(f"{e} ({unit})"),
                order=self._order.get(e),
            )
        self._order.setdefault(e, h.order)
        self.plots[e] = h

    def clear(self) -> None:
        for h in self.plots.values():
            h.data = placeholder(len(h.data))
        self.compare(False)
        for note in self.notes.values():
            note.content = ""

    def compare(self, on: bool) -> None:
        """Show (or hide) the comparison law's error beside the paper's law's."""
        if on == self.comparing:
            return
        self.comparing = on
        for axis in FUNNEL_UNITS:
            self._bounded(axis)

    def update(self, rows: np.ndarray, other: np.ndarray | None = None) -> None:
        """Draw the window ending at the last of ``rows`` (the paper's law, or the one law);
        ``other``: the comparison law's rows, drawn on the error panels at the same times."""
        if not len(rows):
            return
        f = view.finite
        r = rows[view.rolling_window(rows[:, COL["t"]], WINDOW_S, MAX_POINTS)]
        t = f(r[:, COL["t"]])
        for axis in ("x", "y", "psi"):
            e = f"e_{axis}"
            mine = f(r[:, COL[e]])
            data: tuple[np.ndarray, ...] = (
                t,
                mine,
                f(r[:, COL[f"ebar_{axis}"]]),
                f(-r[:, COL[f"elow_{axis}"]]),
            )
            if self.comparing:
                # the comparison law's e at the same times (e itself before it has rows:
                # an all-NaN series stops uPlot drawing)
                cmp = mine
                if other is not None and len(other):
                    cmp = f(np.interp(t, other[:, COL["t"]], other[:, COL[e]], left=np.nan, right=np.nan))
                data = data + (cmp,)
            self.plots[e].data = data
        self._clipped("tau", t, r[:, [COL["tau_u"], COL["tau_r"]]])
        self._clipped("est", t, r[:, [COL["theta_hat"], COL["m11_hat"], COL["m33_hat"]]])
        self.plots["nuss"].data = (t, f(r[:, COL["N2"]]), f(r[:, COL["chi2"]]))

    def _clipped(self, key: str, t: np.ndarray, cols: np.ndarray) -> None:
        """Draw ``cols`` clipped to a range that holds 99 % of the window when a peak is far
        above it (the paper's law: inputs of 1e10 N in the first milliseconds, then 1e4 N;
        m33_hat at 4000 for a second, then 20), and say so under the panel. Clipped data,
        not a new y scale or title: viser 1.1's panel stops taking data once an option
        other than its data changes after creation."""
        limit, peak = view.robust_limit(cols)
        note = f"_Peaks up to {peak:.3g} are drawn at ±{limit:.3g}._" if peak > limit else ""
        if self.notes[key].content != note:
            self.notes[key].content = note
        shown = np.clip(cols, -limit, limit)
        self.plots[key].data = (t,) + tuple(view.finite(shown[:, i]) for i in range(shown.shape[1]))
