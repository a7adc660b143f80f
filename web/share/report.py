"""A one-page summary of a run (or a compare pair), as one HTML file to attach to a review.

What it holds, each part computed from the stored run: the scenario (its preset's label
and every field that differs from that preset, with both values; the full scenario as
JSON), how each run ended (the dashboard's plain sentence, its technical one, the
machine-readable end cause), the metrics (the dashboard's table, and any other metric
stored), the whole event log, and the funnel and input plots as PNG images embedded in the
page (base64). It prints to PDF from a browser (A4, the plots kept whole on a page).
"""

from __future__ import annotations

import base64
import html
import io
import json
from datetime import UTC, datetime

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from server import __version__
from sim_core.presets import changes, preset_names
from sim_core.scenario import Scenario
from web import plot_data, wording
from web.columns import COL
from web.plots import BOUND_STROKE, COMPARE_STROKES, FUNNEL_UNITS, LAW_STROKES
from web.share.source import RunRecord, Shared

#: rows a plot draws at most per run: the min and max of each slice are kept, so no peak is lost
PLOT_SLICES = 2000


def _colour(i: int) -> str:
    return LAW_STROKES["ppc"] if i == 0 else COMPARE_STROKES[0]


def envelope(t: np.ndarray, y: np.ndarray, slices: int = PLOT_SLICES) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` thinned to the minimum and maximum of each of ``slices`` slices, in time
    order: a plot of it shows every peak of the full series."""
    n = len(t)
    if n <= 2 * slices:
        return t, y
    edges = np.linspace(0, n, slices + 1).astype(int)
    keep: list[int] = []
    for a, b in zip(edges[:-1], edges[1:]):
        part = y[a:b]
        finite = np.isfinite(part)
        if not finite.any():
            keep.append(a)
            continue
        lo = a + int(np.nanargmin(np.where(finite, part, np.nan)))
        hi = a + int(np.nanargmax(np.where(finite, part, np.nan)))
        keep += sorted({lo, hi})
    idx = np.asarray(keep)
    return t[idx], y[idx]


def _png(fig: Figure) -> str:
    buf = io.BytesIO()
    FigureCanvasAgg(fig)
    fig.savefig(buf, format="png", dpi=110)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def funnel_figure(shared: Shared) -> str:
    """e_x, e_y, e_psi of each run between their bounds, over the whole run: a PNG, base64."""
    fig = Figure(figsize=(9.0, 7.2))
    axes = fig.subplots(3, 1, sharex=True)
    longest = max(shared, key=lambda r: r.t_end)
    t_b = longest.rows[:, COL["t"]]
    for ax, a in zip(axes, ("x", "y", "psi")):
        for i, run in enumerate(shared):
            t, e = envelope(run.rows[:, COL["t"]], run.rows[:, COL[f"e_{a}"]])
            ax.plot(t, e, color=_colour(i), linewidth=1.3, label=wording.LAW_NAMES.get(run.law, run.law))
        for col, sign in ((f"ebar_{a}", 1.0), (f"elow_{a}", -1.0)):
            t, b = envelope(t_b, sign * longest.rows[:, COL[col]])
            ax.plot(
                t, b, color=BOUND_STROKE, linestyle="--", linewidth=1.0, label="bounds" if sign > 0 else None
            )
        values = np.concatenate(
            [r.rows[:, COL[f"e_{a}"]] for r in shared] + [longest.rows[:, COL[f"ebar_{a}"]]]
        )
        limit, peak = plot_data.robust_limit(
            np.r_[values, -longest.rows[:, COL[f"elow_{a}"]]], q=99.5, headroom=1.15
        )
        ax.set_ylim(-limit, limit)
        _off_range(ax, limit, peak, FUNNEL_UNITS[a])
        ax.set_ylabel(f"e_{a} ({FUNNEL_UNITS[a]})")
        ax.grid(True, color="#e4e4e4")
    axes[0].legend(loc="upper right", fontsize=8, ncol=len(shared) + 1)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Tracking errors inside their funnels (dashed: the prescribed bounds)", fontsize=11)
    fig.tight_layout()
    return _png(fig)


def _off_range(ax: Axes, limit: float, peak: float, unit: str) -> None:
    """Say on the plot when its range leaves out a peak (plot_data.robust_limit clipped it)."""
    if peak > limit:
        ax.text(
            0.01,
            0.96,
            f"peak |value| {peak:.4g} {unit} is off this range (±{limit:.3g} {unit})",
            transform=ax.transAxes,
            fontsize=8,
            va="top",
            color="#8a1c1c",
        )


def input_figure(shared: Shared) -> str:
    """tau_u and tau_r of each run over the whole run: a PNG, base64."""
    fig = Figure(figsize=(9.0, 4.8))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, (col, unit) in zip(axes, (("tau_u", "N"), ("tau_r", "N m"))):
        for i, run in enumerate(shared):
            t, v = envelope(run.rows[:, COL["t"]], run.rows[:, COL[col]])
            ax.plot(t, v, color=_colour(i), linewidth=1.1, label=wording.LAW_NAMES.get(run.law, run.law))
        limit, peak = plot_data.robust_limit(np.concatenate([r.rows[:, COL[col]] for r in shared]))
        ax.set_ylim(-limit, limit)
        _off_range(ax, limit, peak, unit)
        ax.set_ylabel(f"{col} ({unit})")
        ax.grid(True, color="#e4e4e4")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("Control inputs", fontsize=11)
    fig.tight_layout()
    return _png(fig)


def _figure(alt: str, png_b64: str) -> str:
    return f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{png_b64}"></figure>'


def _e(v: object) -> str:
    return html.escape(str(v))


def _value(v: object) -> str:
    return json.dumps(v) if not isinstance(v, float) else f"{v:.7g}"


def changes_table(sc: Scenario) -> str:
    """Every field that differs from the preset the scenario is named after, both values."""
    if sc.name not in preset_names():
        return (
            f"<p>The scenario <code>{_e(sc.name)}</code> is not a preset: there is nothing to "
            "compare it with. It is given in full below.</p>"
        )
    found = changes(sc)
    if not found:
        return f"<p>The scenario is the preset <code>{_e(sc.name)}</code> as it ships: no field differs.</p>"
    rows = "".join(
        f"<tr><td><code>{_e(path)}</code></td><td>{_e(_value(was))}</td><td>{_e(_value(now))}</td></tr>"
        for path, was, now in found
    )
    return (
        f"<p>{len(found)} field(s) differ from the preset <code>{_e(sc.name)}</code>:</p>"
        f"<table><tr><th>field</th><th>preset</th><th>this run</th></tr>{rows}</table>"
    )


def metrics_table(shared: Shared) -> str:
    """The dashboard's metrics (its labels, units and "better" rule), then any other
    metric stored, one column per run."""
    by_law = {r.law: r.view.metrics or {} for r in shared}
    laws = list(by_law)
    two = len(laws) == 2
    head = "".join(f"<th>{_e(wording.LAW_NAMES.get(law, law))}</th>" for law in laws)
    out = [f"<table><tr><th>metric</th>{head}{'<th>better</th>' if two else ''}</tr>"]
    known = set()
    for key, label, unit, better in wording.METRIC_ROWS:
        known.add(key)
        values = {law: by_law[law].get(key) for law in laws}
        win = wording.better_of(values, better) if two else None
        cells = "".join(f"<td class=num>{_e(wording.fmt_number(values[law]))}</td>" for law in laws)
        won = f"<td>{_e(wording.LAW_NAMES.get(win, win) if win else '')}</td>" if two else ""
        out.append(f"<tr><td>{_e(f'{label} ({unit})' if unit else label)}</td>{cells}{won}</tr>")
    extra = sorted({k for m in by_law.values() for k in m} - known)
    for key in extra:
        cells = "".join(f"<td class=num>{_e(wording.fmt_number(by_law[law].get(key)))}</td>" for law in laws)
        out.append(f"<tr><td><code>{_e(key)}</code></td>{cells}{'<td></td>' if two else ''}</tr>")
    out.append("</table>")
    if two:
        out.append(
            "<p class=note>better: the law with the lower value (the higher for the funnel "
            "margin); blank for a tie or a missing value.</p>"
        )
    return "".join(out)


def _ending(run: RunRecord) -> str:
    v = run.view
    cause = v.end_cause.value if v.end_cause is not None else "none recorded"
    technical = run.technical_end().rstrip(".")
    said = f"; the server's words: {v.reason.rstrip('.')}" if v.reason and v.reason not in technical else ""
    return (
        f"<h3>{_e(wording.LAW_NAMES.get(run.law, run.law))}, run <code>{_e(v.id)}</code>: {_e(v.status)}</h3>"
        f"<p class=plain>{_e(run.plain_end())}</p>"
        f"<p>{_e(technical)}. End cause <code>{_e(cause)}</code>{_e(said)}.</p>"
        f"<p class=note>Recorded {v.progress.rows:,} rows, to t = {run.t_end:.2f} s of "
        f"{v.progress.duration:g} s; "
        f"created {_e(_when(v.created))}, ended {_e(_when(v.finished))}.</p>"
    )


def _when(t: datetime | None) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S UTC") if t is not None else "—"


def _events(run: RunRecord) -> str:
    events = [e.model_dump(mode="json") for e in run.view.events]
    if not events:
        return (
            f"<p>Run <code>{_e(run.view.id)}</code>: no control was applied (no gain change, "
            "pause or speed change).</p>"
        )
    items = "".join(f"<li>{_e(wording.event_line(e))}</li>" for e in events)
    return f"<p>Run <code>{_e(run.view.id)}</code>, {len(events)} event(s):</p><ol>{items}</ol>"


STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; max-width: 60em; margin: 1.5em auto; padding: 0 1em;
       color: #1a1a1a; }
h1 { font-size: 1.45em; margin-bottom: 0.2em; }
h2 { font-size: 1.15em; margin-top: 1.4em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1em; margin-bottom: 0.2em; } .plain { font-size: 1.1em; font-weight: 600; }
table { border-collapse: collapse; margin: 0.5em 0; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; } .note { color: #555; font-size: 0.9em; }
figure { margin: 1em 0; page-break-inside: avoid; break-inside: avoid; } img { max-width: 100%; }
pre { font-size: 0.75em; white-space: pre-wrap; background: #f6f6f6; padding: 0.6em; }
@media print {
  @page { size: A4; margin: 14mm; }
  body { margin: 0; max-width: none; font-size: 11px; }
  h2 { page-break-after: avoid; break-after: avoid; } table, ol { page-break-inside: avoid; }
}
"""


def report_html(shared: Shared, generated: datetime | None = None) -> str:
    """The summary page of ``shared`` (a run, or a compare pair), as one HTML document."""
    first = shared[0]
    sc = Scenario.from_record(first.view.scenario)
    label = wording.scenario_label(sc)
    runs = ", ".join(
        f"run <code>{_e(r.view.id)}</code> ({_e(wording.LAW_NAMES.get(r.law, r.law))})" for r in shared
    )
    when = _when(generated or datetime.now(UTC))
    scenario_json = json.dumps(first.view.scenario, indent=1, sort_keys=False)
    both = len(shared) == 2
    parts = [
        "<!doctype html><html lang=en><head><meta charset=utf-8>",
        f"<title>{_e(label)}: run {_e(first.view.id)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{_e(label)}</h1>",
        f"<p>{runs}{' (a compare pair: the same scenario under both laws)' if both else ''}.</p>",
        "<h2>How it ended</h2>",
        *(_ending(r) for r in shared),
        "<h2>Scenario</h2>",
        changes_table(sc),
        f"<p>Duration {sc.duration:g} s, recorded at {sc.record_rate:g} Hz; law of the first run: "
        f"{_e(wording.LAW_SUBJECTS.get(sc.controller.law, sc.controller.law))}.</p>",
        "<h2>Metrics</h2>",
        metrics_table(shared),
        "<h2>Funnels and inputs</h2>",
        _figure("e_x, e_y and e_psi against time with their funnel bounds", funnel_figure(shared)),
        _figure("tau_u and tau_r against time", input_figure(shared)),
        "<h2>Event log</h2>",
        *(_events(r) for r in shared),
        "<h2>The scenario in full</h2>",
        f"<pre>{_e(scenario_json)}</pre>",
        f"<p class=note>Made by auv-ppc {_e(__version__)} at {_e(when)} from the stored run"
        f"{'s' if both else ''}; the recorded series: "
        + ", ".join(f"<code>{_e(r.view.links.data_csv)}</code>" for r in shared)
        + ".</p></body></html>",
    ]
    return "".join(parts)
