"""Pure pieces of the engineer's plots (no viser imports): which signals can be drawn, a
min/max thinning that keeps peaks, vertical markers at a run's events, a stored run
aligned on the live one's times, and the speed a run actually plays at.

Each is a function of arrays in, arrays out, tested alone (tests/web/test_plots_signals.py);
``web.plots.PlotPanel`` draws what they return.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from sim_core.simulate import COLUMNS
from web.columns import COL

# --- the signals a panel can show -----------------------------------------------------------

#: unit of each recorded column (the simulation's COLUMNS), for axis labels
UNITS: dict[str, str] = {
    "t": "s",
    "x": "m",
    "y": "m",
    "psi": "rad",
    "u": "m/s",
    "v": "m/s",
    "r": "rad/s",
    "x_d": "m",
    "y_d": "m",
    "psi_d": "rad",
    "psi_alpha": "rad",
    "e_x": "m",
    "e_y": "m",
    "e_psi": "rad",
    "ebar_x": "m",
    "elow_x": "m",
    "ebar_y": "m",
    "elow_y": "m",
    "ebar_psi": "rad",
    "elow_psi": "rad",
    "tau_u": "N",
    "tau_r": "N m",
    "theta_hat": "",
    "m11_hat": "kg",
    "m22_hat": "kg",
    "m33_hat": "kg m^2",
    "lambda2": "",
    "chi2": "",
    "N2": "",
}

#: the x-y track (y against x: reference and vehicle), offered beside the columns
TRACK = "x-y track"


def signal_label(name: str) -> str:
    """A column with its unit, as the picker and the axis show it: ``u (m/s)``."""
    unit = UNITS.get(name, "")
    return f"{name} ({unit})" if unit else name


def signal_options() -> tuple[str, ...]:
    """What a panel's picker offers: every recorded column but time, then the x-y track."""
    return tuple(signal_label(c) for c in COLUMNS if c != "t") + (TRACK,)


def signal_from_label(label: str) -> str:
    """The column name of a picker entry (``TRACK`` for the track)."""
    if label == TRACK:
        return TRACK
    name = label.split(" (", 1)[0]
    if name not in COL:
        raise KeyError(f"not a recorded column: {label!r}")
    return name


# --- min/max thinning -------------------------------------------------------------------------


def minmax_indices(y: np.ndarray, buckets: int) -> np.ndarray:
    """Rows to draw of ``y`` (n rows, k columns): in each of ``buckets`` equal runs of rows,
    the rows holding each column's minimum and maximum, plus the first and the last row.

    So a thinned plot keeps every peak an even thinning would step over (the ~100 Hz input
    chatter of a long run). At most ``2 k buckets + 2`` sorted unique indices; every row
    when ``n`` is no more than that. NaN values are ignored (a bucket of NaN keeps its first row).
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim == 1:
        y = y[:, None]
    n, k = y.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if buckets < 1 or n <= 2 * k * buckets + 2:
        return np.arange(n, dtype=np.int64)
    edges = np.linspace(0, n, buckets + 1).round().astype(np.int64)
    keep = [np.array([0, n - 1], dtype=np.int64)]
    # NaN is neither a minimum nor a maximum: +inf / -inf in its place
    lo_fill = np.where(np.isnan(y), np.inf, y)
    hi_fill = np.where(np.isnan(y), -np.inf, y)
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        keep.append(a + np.argmin(lo_fill[a:b], axis=0))
        keep.append(a + np.argmax(hi_fill[a:b], axis=0))
    return np.unique(np.concatenate(keep))


def bucket_edges(n: int, buckets: int) -> np.ndarray:
    """The row boundaries ``minmax_indices`` uses (for tests and callers that check)."""
    return np.linspace(0, n, buckets + 1).round().astype(np.int64)


# --- markers at events --------------------------------------------------------------------------

#: marker kinds (one series each, with a legend in words) and the event types they mark
MARKER_KINDS: dict[str, tuple[str, ...]] = {
    "gain change": ("set_gains",),
    "pause / resume": ("pause", "resume"),
    "speed change": ("speed",),
}
#: the marker at the end of a law's run while the other law of the pair goes on: no event
#: of the run's log, so not among MARKER_KINDS; drawn only on a panel that draws such a law
ENDED = "run ended"
MARKER_STROKES = {
    "gain change": "#2a9d2a",
    "pause / resume": "#7a7a7a",
    "speed change": "#c040c0",
    ENDED: "#e0245e",  # red-ish, apart from the funnel bounds' #d03030 and N(chi2)'s #c03030
}


def event_times(events: Iterable[dict[str, Any]], kind: str) -> list[float]:
    """The times (s) of a run's events of a marker kind, sorted, finite only."""
    types = MARKER_KINDS[kind]
    out = []
    for e in events:
        t = e.get("t")
        if str(e.get("type")) in types and isinstance(t, int | float) and math.isfinite(t):
            out.append(float(t))
    return sorted(out)


#: a marker series is drawn on its own scale of range (0, 1): it rests at MARK_LOW, below
#: the plot (drawn clipped away), and rises to MARK_HIGH, the top, at each marker
MARK_LOW, MARK_HIGH = -1.0, 1.0


def with_markers(
    t: np.ndarray,
    cols: Sequence[np.ndarray],
    marks: Sequence[Sequence[float]],
    t_end: float | None = None,
) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """The data of a panel with vertical markers, in uPlot's aligned form (one x for all).

    uPlot has no vertical lines, and viser 1.1 sends its data as typed arrays, so a
    series has no gaps (a NaN is stepped over: the line joins its neighbours). So each
    marker series rests at ``MARK_LOW`` (below its plot, on a scale of range (0, 1)) and
    each marker is three extra rows at its time ``tm``: ``MARK_LOW``, ``MARK_HIGH``,
    ``MARK_LOW``: a vertical segment from the bottom to the top. The other series take their
    value interpolated at ``tm``, so their lines are drawn as before. ``marks``: one list of
    times per marker series; times outside ``t[0] .. max(t[-1], t_end)`` are left out
    (``t_end``: the run's time now, which an event such as a pause may be at, past the
    last row received; the lines are held flat to it).

    Returns the new x, the columns on it, and one series per entry of ``marks``.
    """
    t = np.asarray(t, dtype=np.float64)
    plain = [np.asarray(c, dtype=np.float64) for c in cols]
    if len(t) == 0:
        return t, plain, [np.zeros(0) for _ in marks]
    lo, hi = t[0], max(t[-1], t_end if t_end is not None else t[-1])
    new_t, owner, level = [], [], []
    for j, times in enumerate(marks):
        for tm in times:
            if lo <= tm <= hi:
                new_t += [tm, tm, tm]
                owner += [j, j, j]
                level += [MARK_LOW, MARK_HIGH, MARK_LOW]
    if not new_t:
        return t, plain, [np.full(len(t), MARK_LOW) for _ in marks]
    extra_t = np.asarray(new_t)
    all_t = np.concatenate([t, extra_t])
    # stable: data rows before the markers at the same time, a marker's rows in their order
    order = np.argsort(all_t, kind="stable")
    x = all_t[order]
    out_cols = []
    for c in plain:
        ok = np.isfinite(c)
        filled = np.interp(extra_t, t[ok], c[ok]) if ok.any() else np.full(len(extra_t), np.nan)
        out_cols.append(np.concatenate([c, filled])[order])
    series = []
    owner_a, level_a = np.asarray(owner), np.asarray(level)
    for j in range(len(marks)):
        m = np.full(len(all_t), MARK_LOW)
        m[len(t) :][owner_a == j] = level_a[owner_a == j]
        series.append(m[order])
    return x, out_cols, series


# --- a law that ended while the other goes on -------------------------------------------------

#: a law is "drawn past its end" once the time shown is this far past its last row: a shorter
#: flat tail is under 1 % of the 60 s window (and a pair stopped together ends a few rows apart)
ENDED_PAST_S = 0.5
#: the columns that are the scenario's, not a law's: the reference and the funnel, the same
#: for both laws of a pair (the rows of the law that goes on carry them past the other's end)
SCENARIO_COLUMNS = ("t", "x_d", "y_d", "psi_d") + tuple(
    f"{b}_{a}" for a in ("x", "y", "psi") for b in ("ebar", "elow")
)


def ended_laws(ends: Iterable[tuple[str, float]], t_shown: float) -> dict[str, float]:
    """The laws drawn past their end: of ``ends`` (law, time of its last row, s) for the runs
    that are over, those whose last row is more than ``ENDED_PAST_S`` before ``t_shown`` (the
    latest time a panel draws: the law that goes on). Law -> its end time."""
    return {law: float(t) for law, t in ends if math.isfinite(t) and t < t_shown - ENDED_PAST_S}


def carried_on(rows: np.ndarray, other: np.ndarray | None) -> np.ndarray:
    """The rows a pair's panels are drawn on: ``rows`` (the first law's), then the rows of
    ``other`` (the second law's) past the last of them, where the first law has ended and the
    second goes on. On those rows the scenario's columns (time, reference, funnel) are the
    second law's, and the first law's own columns are held at their last finite value (NaN
    if they never had one): a uPlot series of viser 1.1 has no gaps (see ``web.plots``), so
    the panel's legend says that law ended. ``rows`` itself when ``other`` reaches no further."""
    if other is None or not len(other) or not len(rows):
        return rows
    t_end = rows[-1, COL["t"]]
    later = other[other[:, COL["t"]] > t_end]
    if not len(later):
        return rows
    ok = np.isfinite(rows)
    last_ok = len(rows) - 1 - np.argmax(ok[::-1], axis=0)  # per column: its last finite row
    held = np.where(ok.any(axis=0), rows[last_ok, np.arange(rows.shape[1])], np.nan)
    tail = np.repeat(held[None, :], len(later), axis=0)
    keep = [COL[c] for c in SCENARIO_COLUMNS]
    tail[:, keep] = later[:, keep]
    return np.concatenate([rows, tail])


def span(cols: Iterable[np.ndarray]) -> tuple[float, float]:
    """The finite range of some series (the height of a panel's markers); (0, 1) if none."""
    vals = [np.asarray(c, dtype=np.float64) for c in cols]
    finite = np.concatenate([v[np.isfinite(v)] for v in vals]) if vals else np.zeros(0)
    if not len(finite):
        return 0.0, 1.0
    lo, hi = float(finite.min()), float(finite.max())
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def xy_paths(paths: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Paths ``(x, y)`` (the vehicle's, the reference's...) as one data set of uPlot's
    aligned form: the x of every path one after the other, and per path a series holding
    its y in its own block and NaN elsewhere. Rows with a non-finite x or y are left out.
    The x are in path order, not sorted: see ``web.plots`` for how the panel is drawn all
    the same (fixed x and y ranges: then the NaN before and after a block draw nothing)."""
    xs, ys = [], []
    for x, y in paths:
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        ok = np.isfinite(x) & np.isfinite(y)
        xs.append(x[ok])
        ys.append(y[ok])
    x_all = np.concatenate(xs) if xs else np.zeros(0)
    series, at = [], 0
    for y in ys:
        s = np.full(len(x_all), np.nan)
        s[at : at + len(y)] = y
        series.append(s)
        at += len(y)
    return x_all, series


# --- a second run on the same times ---------------------------------------------------------


def aligned(
    t: np.ndarray, rows: np.ndarray | None, col: str, outside: np.ndarray | None = None
) -> np.ndarray:
    """Column ``col`` of another run's ``rows`` at the times ``t`` (linear interpolation).
    The comparison law and an overlaid stored run are drawn on the live run's times so.

    Outside that run's time span its first / last value is held: a uPlot series of viser
    1.1 has no gaps (NaN is stepped over), and one starting or ending with NaN leaves its
    chart without a y range (nothing drawn). ``outside``: the values to take there instead
    (the live run's own: an overlay drawn dashed in the live trace's colour then hides
    under it where it has no data). NaN only when ``rows`` has no such values."""
    t = np.asarray(t, dtype=np.float64)
    if rows is None or not len(rows):
        return np.full(len(t), np.nan)
    ts, ys = rows[:, COL["t"]], rows[:, COL[col]]
    ok = np.isfinite(ts) & np.isfinite(ys)
    if not ok.any():
        return np.full(len(t), np.nan)
    out: np.ndarray = np.interp(t, ts[ok], ys[ok])
    if outside is not None:
        beyond = (t < ts[ok][0]) | (t > ts[ok][-1])
        out[beyond] = np.asarray(outside, dtype=np.float64)[beyond]
    return out


# --- the speed a run plays at ------------------------------------------------------------------


class SpeedMeter:
    """Simulated seconds per wall second, measured from the frames of a run.

    ``frame(wall_s, t_sim)`` for each frame received; ``speed()`` is the slope over the
    last ``span_s`` of wall time (None until two frames ``min_wall_s`` apart have come).
    """

    def __init__(self, span_s: float = 3.0, min_wall_s: float = 0.5):
        self.span_s, self.min_wall_s = span_s, min_wall_s
        self._samples: deque[tuple[float, float]] = deque()

    def reset(self) -> None:
        self._samples.clear()

    def frame(self, wall_s: float, t_sim: float) -> None:
        s = self._samples
        if s and t_sim < s[-1][1]:  # a new run (time went back): start again
            s.clear()
        s.append((wall_s, t_sim))
        while len(s) > 2 and wall_s - s[1][0] >= self.span_s:
            s.popleft()

    def speed(self) -> float | None:
        s = self._samples
        if len(s) < 2:
            return None
        (w0, t0), (w1, t1) = s[0], s[-1]
        if w1 - w0 < self.min_wall_s:
            return None
        return (t1 - t0) / (w1 - w0)


# a run counts as keeping its asked speed within this share of it: the meter's slope over a
# few seconds of frames that come in 30 Hz batches wanders by a percent or two
KEPT_SPEED = 0.95


def speed_text(measured: float | None, requested: float | str | None, busy: bool = False) -> str:
    """The readout beside the speed control: ``playing at 9.7x (asked 10x)``; when the server
    says it could not keep the run's speed (``busy``) and the run plays slower than asked:
    ``playing at 0.8x of 2x: the server is busy``, so a slow run is not taken for a slow
    controller (a run at or above its speed is never said to be slowed)."""
    asked = _asked(requested)
    if measured is None:
        return f"Speed: asked {asked}, measuring..."
    if busy and isinstance(requested, (int, float)) and measured < KEPT_SPEED * requested:
        return f"Speed: playing at {measured:.3g}x of {asked}: the server is busy"
    return f"Speed: playing at {measured:.3g}x (asked {asked})"


def played_text(measured: float | None, requested: float | str | None, next_label: str) -> str:
    """The readout once the tab's runs have ended: what the last one played at, in the past,
    and what the Speed box now says the next run starts at (a demo's next run starts slowly
    again), so the box and the line under it never disagree."""
    asked = _asked(requested)
    played = "" if measured is None else f"the run played at {measured:.3g}x (asked {asked}); "
    return f"Speed: {played}the next run starts at {next_label}"


def _asked(requested: float | str | None) -> str:
    return "as fast as possible" if requested == "max" else (f"{requested:g}x" if requested else "?")


# --- a full-rate window from storage --------------------------------------------------------------


def window_rows(t0: float, t1: float, record_rate: float, n_stored: int) -> tuple[int, int]:
    """The stored row range [start, stop) of the times t0..t1 (s) at ``record_rate`` (Hz),
    clipped to the rows there are (row i is at t = i / record_rate)."""
    lo, hi = sorted((float(t0), float(t1)))
    start = max(0, min(n_stored, int(math.floor(lo * record_rate))))
    stop = max(start, min(n_stored, int(math.ceil(hi * record_rate)) + 1))
    return start, stop
