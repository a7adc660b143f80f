"""The Studies tab's pictures of a study (viser's uPlot types only): the outcome of its samples as
a heat map (two axes) or a scatter of a KPI (one axis), and a tune's best-so-far curve.

Numbers in, pixels or uPlot data out, tested alone (tests/web/test_studies_tab.py). A heat
map is an image rendered here with numpy: one cell per grid point, or per bin of a drawn
axis; green held ... red not held (the fraction of the samples that ran), or a chosen KPI
from dark to light, grey where no sample ran. A scatter is held green, not held red. A sample
refused (``studies.kpis.REFUSED``: its values make no valid Scenario, so it did not run) has
no value: it is in no fraction and no series, and the caption and the cell list count it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from viser import uplot

from server.studies import TrialView
from studies.kpis import HELD, REFUSED
from studies.kpis import outcome as sample_outcome
from studies.spec import GridAxis, NormalAxis, Study, UniformAxis

#: what a map may be coloured by: held, or a numeric KPI
COLOUR_BY = ("held", "min_funnel_margin", "iae_norm", "max_abs_tau_u_after_1s", "int_tau_u_sq", "t_end")
#: cells of a drawn (uniform) axis in the heat map
BINS = 8
MAP_PX = 320  # the heat map's side, pixels (before the cell borders)
HELD_RGB = np.array([46, 160, 67], dtype=float)
NOT_HELD_RGB = np.array([208, 48, 48], dtype=float)
LOW_RGB = np.array([40, 40, 120], dtype=float)
HIGH_RGB = np.array([250, 220, 60], dtype=float)
EMPTY_RGB = np.array([215, 215, 215], dtype=float)


def grid_edges(values: list[float]) -> np.ndarray:
    """The edges of a grid axis's cells: halfway between its (sorted) values."""
    v = np.unique(np.asarray(values, dtype=float))
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mids = (v[:-1] + v[1:]) / 2
    return np.concatenate([[v[0] - (v[1] - v[0]) / 2], mids, [v[-1] + (v[-1] - v[-2]) / 2]])


def bin_edges(lo: float, hi: float, n: int = BINS) -> np.ndarray:
    """The edges of a drawn axis's cells: ``n`` bins of [lo, hi]."""
    if hi <= lo:
        return np.array([lo - 0.5, lo + 0.5])
    return np.linspace(lo, hi, n + 1)


def axis_edges(axis: GridAxis | UniformAxis | NormalAxis) -> np.ndarray:
    """The cells of a study's axis in its map (a grid's values are numbers here)."""
    if isinstance(axis, GridAxis):
        return grid_edges([number(v) for v in axis.grid])
    lo, hi = axis.bounds
    return bin_edges(lo, hi)


def cell_index(edges: np.ndarray, x: float) -> int:
    """The cell of ``x`` (clamped to the outer cells)."""
    i = int(np.searchsorted(edges, x, side="right")) - 1
    return min(max(i, 0), len(edges) - 2)


def ramp(f: float, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The colour a fraction ``f`` (clipped to 0 .. 1) of the way from ``low`` to ``high``."""
    rgb: np.ndarray = low + (high - low) * min(max(f, 0.0), 1.0)
    return rgb


def heat_map(
    xs: np.ndarray, ys: np.ndarray, values: np.ndarray, x_edges: np.ndarray, y_edges: np.ndarray, held: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The mean of ``values`` per cell (NaN where no sample fell) and its RGB image (uint8,
    axis 1 left to right, axis 2 bottom to top; cells apart by a white line). ``held``:
    ``values`` are 0/1 (the fraction held, red to green); else a KPI, dark to light over its
    range."""
    nx, ny = len(x_edges) - 1, len(y_edges) - 1
    total = np.zeros((ny, nx))
    count = np.zeros((ny, nx))
    for x, y, v in zip(xs, ys, values):
        if not math.isfinite(v):
            continue
        i, j = cell_index(x_edges, x), cell_index(y_edges, y)
        total[j, i] += v
        count[j, i] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    finite = mean[np.isfinite(mean)]
    lo, hi = (0.0, 1.0) if held or not finite.size else (float(finite.min()), float(finite.max()))
    span = hi - lo if hi > lo else 1.0
    cell = max(8, MAP_PX // max(nx, ny))
    img = np.full((ny * cell, nx * cell, 3), 255, dtype=np.uint8)
    for j in range(ny):
        for i in range(nx):
            m = mean[j, i]
            if not math.isfinite(m):
                rgb = EMPTY_RGB
            elif held:
                rgb = ramp(m, NOT_HELD_RGB, HELD_RGB)
            else:
                rgb = ramp((m - lo) / span, LOW_RGB, HIGH_RGB)
            row = ny - 1 - j  # axis 2 upwards
            img[row * cell + 1 : (row + 1) * cell - 1, i * cell + 1 : (i + 1) * cell - 1] = rgb.astype(
                np.uint8
            )
    return mean, img


#: the maps' KPIs in words (the colour bar's label and the map's title)
KPI_WORDS = {
    "held": "fraction of samples held",
    "min_funnel_margin": "min funnel margin (share of its width; < 0: out)",
    "iae_norm": "integral of |e| (IAE)",
    "max_abs_tau_u_after_1s": "max |tau_u| after 1 s (N)",
    "int_tau_u_sq": "integral of tau_u^2 (N^2 s)",
    "t_end": "simulated time reached (s)",
}
FIGURE_PX = (560, 440)  # the drawn map with its axes, ticks and colour bar, pixels
#: at most this many cells carry their number (beyond, the numbers would not be legible)
NUMBERED_CELLS = 64


def _norm(by: str, finite: np.ndarray) -> Any:
    """The colour scale of a KPI: 0 .. 1 for held; for the margin a diverging scale centred
    on 0 (so a map of margins all > 0 is not read as half failed); else its range."""
    from matplotlib import colors

    if by == "held":
        return colors.Normalize(0.0, 1.0)
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if by == "min_funnel_margin":
        half = max(abs(lo), abs(hi), 1e-12)
        return colors.TwoSlopeNorm(vcenter=0.0, vmin=-half, vmax=half)
    return colors.Normalize(lo, hi if hi > lo else lo + 1.0)


def _ticks(edges: np.ndarray, grid: bool) -> np.ndarray:
    """Tick positions of an axis: a grid's values (its cells' centres), a drawn axis's edges."""
    return (edges[:-1] + edges[1:]) / 2 if grid else edges


def draw_map(
    mean: np.ndarray,
    edges: tuple[np.ndarray, np.ndarray],
    names: tuple[str, str],
    grid: tuple[bool, bool],
    by: str,
) -> np.ndarray:
    """The heat map as a picture a reader can read off: cells coloured by ``mean`` with
    their numbers in them, both axes with tick values and their paths, a colour bar with its
    values, the KPI as the title; grey where no sample fell. RGB uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    finite = mean[np.isfinite(mean)]
    cmap_name = {"held": "RdYlGn", "min_funnel_margin": "RdBu"}.get(by, "viridis")
    fig = Figure(figsize=(FIGURE_PX[0] / 100, FIGURE_PX[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    from matplotlib import colormaps

    cmap = colormaps[cmap_name].with_extremes(bad=tuple(EMPTY_RGB / 255))
    norm = _norm(by, finite)
    mesh = ax.pcolormesh(
        edges[0], edges[1], np.ma.masked_invalid(mean), cmap=cmap, norm=norm, edgecolors="white"
    )
    bar = fig.colorbar(mesh, ax=ax)
    bar.set_label(KPI_WORDS.get(by, by))
    ny, nx = mean.shape
    if nx * ny <= NUMBERED_CELLS:
        for j in range(ny):
            for i in range(nx):
                m = mean[j, i]
                if not math.isfinite(m):
                    continue
                shade = np.asarray(cmap(norm(m)))[:3]
                ink = "black" if float(shade @ [0.299, 0.587, 0.114]) > 0.5 else "white"
                xc, yc = (edges[0][i] + edges[0][i + 1]) / 2, (edges[1][j] + edges[1][j + 1]) / 2
                ax.text(xc, yc, f"{m:.2g}", ha="center", va="center", fontsize=12, color=ink)
    for k, set_ticks in enumerate((ax.set_xticks, ax.set_yticks)):
        ticks = _ticks(edges[k], grid[k])
        set_ticks(ticks, [f"{t:.3g}" for t in ticks])
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(KPI_WORDS.get(by, by), fontsize=10)
    fig.tight_layout()
    canvas.draw()  # type: ignore[no-untyped-call]  # Agg's canvas is not annotated
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # type: ignore[no-untyped-call]


def scatter_data(xs: np.ndarray, ys: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, ...]:
    """uPlot data of a one-axis study: x sorted, then the KPI of the held samples and of the
    others (NaN where a sample is in the other series)."""
    order = np.argsort(xs, kind="stable")
    x, y, h = xs[order], ys[order], held[order]
    return x, np.where(h, y, np.nan), np.where(h, np.nan, y)


def number(v: Any) -> float:
    """A KPI or axis value as a float (NaN for a missing, non-numeric or boolean one)."""
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and v is not None else math.nan


def _points_series(label: str, colour: str) -> uplot.Series:
    """A uPlot series drawn as points only (no line)."""
    return {
        "label": label,
        "stroke": "rgba(0,0,0,0)",
        "points": {"show": True, "size": 7, "space": 0, "stroke": colour, "fill": colour},
    }


def no_points() -> tuple[np.ndarray, ...]:
    """uPlot data of a plot with nothing to show yet (an x axis, two empty series)."""
    return (np.array([0.0, 1.0]), np.array([np.nan, np.nan]), np.array([np.nan, np.nan]))


def scatter_series() -> tuple[uplot.Series, ...]:
    """The series of a one-axis study's scatter: the axis, held, not held."""
    return ({"label": "axis"}, _points_series("held", "#2ea043"), _points_series("not held", "#d03030"))


def curve_series() -> tuple[uplot.Series, ...]:
    """The series of a tune's curve: the trial, each trial's objective, the best so far."""
    return (
        {"label": "trial"},
        _points_series("objective", "#888888"),
        {"label": "best so far", "stroke": "#1e6ee6", "width": 2},
    )


#: the KPIs whose lowest value is the worst (of the others, the highest is)
WORST_IS_LOW = frozenset({"held", "min_funnel_margin", "t_end"})


@dataclass(frozen=True)
class Cell:
    """A cell of the map, to be replayed: where it is (``place``: each axis's value, or its
    range for a drawn axis), its line in the list under the map (``line``: the place, the
    value in it, the sample), and the sample a replay plays (the worst of the cell's)."""

    place: str
    line: str
    sample: int


def kpi_of(kpis: dict[str, Any], by: str) -> float:
    """A sample's value of ``by``: 1 or 0 for held (NaN for a refused sample: it did not
    run), else the KPI (NaN where it has none)."""
    if by != "held":
        return number(kpis.get(by))
    result = sample_outcome(kpis)
    return math.nan if result == REFUSED else float(result == HELD)


def _where(path: str, edges: np.ndarray, i: int, grid: bool) -> str:
    """A cell's place on one axis: a grid's value, a drawn axis's range."""
    if grid:
        return f"{path} = {(edges[i] + edges[i + 1]) / 2:.3g}"
    return f"{path} {edges[i]:.3g} to {edges[i + 1]:.3g}"


def cells(
    study: Study, samples: dict[int, tuple[dict[str, Any], dict[str, Any]]], by: str
) -> tuple[Cell, ...]:
    """The map's cells with a sample (of its first two axes), as the map reads: its top row
    first, each row left to right. A cell's sample is its worst by ``by`` (a held sample
    only where none failed), its value the mean the map shows."""
    axes = list(study.axes)[:2]
    if not axes:
        return ()
    edges = [axis_edges(study.axes[p]) for p in axes]
    grid = [isinstance(study.axes[p], GridAxis) for p in axes]
    members: dict[tuple[int, ...], list[int]] = {}
    for k in sorted(samples):
        coords = [number(samples[k][0].get(p)) for p in axes]
        if all(math.isfinite(c) for c in coords):
            key = tuple(cell_index(e, c) for e, c in zip(edges, coords))
            members.setdefault(key, []).append(k)
    worst = min if by in WORST_IS_LOW else max
    out = []
    for key in sorted(members, key=lambda c: (-c[1] if len(c) > 1 else 0, c[0])):
        ks = members[key]
        values = {k: kpi_of(samples[k][1], by) for k in ks}
        finite = [k for k in ks if math.isfinite(values[k])]
        pick = worst(finite, key=lambda k: values[k]) if finite else ks[0]
        place = ", ".join(_where(p, edges[n], key[n], grid[n]) for n, p in enumerate(axes))
        refused = sum(1 for k in ks if sample_outcome(samples[k][1]) == REFUSED)
        if by == "held":
            held = sum(1 for k in ks if values[k] == 1.0)
            run = len(ks) - refused
            if run == 0:
                value = "refused (not run)" if refused == 1 else f"{refused} refused (not run)"
            elif len(ks) == 1:
                value = "held" if held else "not held"
            else:
                value = f"held {held} of {run}" + (f" run, {refused} refused" if refused else "")
        else:
            value = f"{np.mean([values[k] for k in finite]):.2g}" if finite else "no value"
        which = f"sample {pick}" + (f", the worst of {len(ks)}" if len(ks) > 1 else "")
        out.append(Cell(place, f"{place}: {value} ({which})", pick))
    return tuple(out)


def refused_words(refused: int, where: str) -> str:
    """The refused samples of a map, counted (nothing when none was): " 2 samples refused
    (not run: their values make no valid Scenario), in no cell." (``where``: "in no cell")."""
    if not refused:
        return ""
    if refused == 1:
        return f" 1 sample refused (not run: its values make no valid Scenario), {where}."
    return f" {refused} samples refused (not run: their values make no valid Scenario), {where}."


@dataclass(frozen=True)
class Outcome:
    """What the Studies tab shows of a study's samples so far: a heat map (``image``, two
    axes) or a scatter (``scatter``, uPlot data, under ``title``; one axis), a caption, and
    its cells to replay (``cells``)."""

    caption: str
    image: np.ndarray | None = None
    scatter: tuple[np.ndarray, ...] | None = None
    title: str = ""
    cells: tuple[Cell, ...] = ()


def outcome(
    study: Study, samples: dict[int, tuple[dict[str, Any], dict[str, Any]]], by: str
) -> Outcome | None:
    """The outcome map of ``samples`` (index -> (axis values, KPIs)) coloured by ``by``
    (``COLOUR_BY``); None for a study without axes."""
    axes = list(study.axes)
    indices = sorted(samples)
    held = np.array([sample_outcome(samples[k][1]) == HELD for k in indices])
    refused = sum(1 for k in indices if sample_outcome(samples[k][1]) == REFUSED)
    value = np.array([kpi_of(samples[k][1], by) for k in indices])
    coords = [np.array([number(samples[k][0].get(p)) for k in indices]) for p in axes]
    if len(axes) >= 2:
        edges = [axis_edges(study.axes[p]) for p in axes[:2]]
        mean, _ = heat_map(coords[0], coords[1], value, edges[0], edges[1], held=by == "held")
        grid = (isinstance(study.axes[axes[0]], GridAxis), isinstance(study.axes[axes[1]], GridAxis))
        img = draw_map(mean, (edges[0], edges[1]), (axes[0], axes[1]), grid, by)
        scale = {
            "held": "red none held, green all",
            "min_funnel_margin": "blue above 0 (inside the funnel), red below, white at 0",
        }.get(by, "its colour bar gives the values")
        caption = (
            f"Heat map of **{KPI_WORDS.get(by, by)}**, the mean of each cell's samples that ran "
            f"({scale}; grey: no sample ran): **{axes[0]}** left to right, **{axes[1]}** bottom to "
            f"top. Samples 0 to {study.n_samples - 1}: the last axis fastest."
            f"{refused_words(refused, 'in no cell')} To replay a cell, pick it under Cell to replay "
            "(or enter a sample), then press Replay in 3D."
        )
        return Outcome(caption, image=img, title=KPI_WORDS.get(by, by), cells=cells(study, samples, by))
    if len(axes) == 1:
        caption = (
            f"Each point a sample that ran: green held, red not held. Samples 0 to "
            f"{study.n_samples - 1}.{refused_words(refused, 'not drawn')}"
        )
        return Outcome(
            caption,
            scatter=scatter_data(coords[0], value, held),
            title=f"{by} against {axes[0]}",
            cells=cells(study, samples, by),
        )
    return None


def curve_data(trials: Sequence[TrialView]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uPlot data of a tune's curve (at least one trial): each trial's objective and the
    best so far (NaN where none), against the trial number."""
    t = np.array([float(m.trial) for m in trials])
    obj = np.array([number(m.objective) for m in trials])
    best = np.array([number(m.best) for m in trials])
    if len(t) == 1:  # uPlot needs two x values to draw an axis
        t, obj, best = np.append(t, t[0] + 1), np.append(obj, np.nan), np.append(best, np.nan)
    return t, obj, best
