"""``auv-ppc robustness``: how far the paper's robustness claim goes in our implementation.

Runs Monte Carlo studies (studies/spec.py) on the study engine into the study database: the
fraction of samples whose funnels all hold to the end, with its 95 % Wilson interval, against

* mass error: every mass factor ``vehicle.mass_scale.{0,1,2}`` drawn uniformly within
  +-10 %, +-30 %, +-50 %;
* a steady current: its speed on a grid, its direction drawn uniformly;
* a Gauss-Markov current: its standard deviation on a grid, a fresh seed per sample;
* the initial offset: the initial position drawn uniformly within 95 % of the funnel's start;

for the demo presets over their full horizon and for the paper's law (Case 1) with the fix
the dashboard suggests (K2 = 1200, delta = 0.02) over :data:`FIX_HORIZON` s. Writes
``robustness.md``, a PNG figure per base and the exact study specs (``specs/*.json``, each
runnable by ``auv-ppc study run``). Every number comes from the stored KPIs, counted as
studies.kpis.summarise counts them for `auv-ppc study show`, REST and the dashboard: every
sample is held, not held or refused (its values make no valid Scenario, e.g. an initial
error outside its funnel: stored with status ``invalid``, not run), and a fraction held is
over the samples that ran, the refused counted beside it.

Every sentence with a number or a verdict is computed from the rows, by the rule the report
states (:func:`rule_text`): a cell *holds* when its Wilson lower bound is at least
:data:`HOLD_LEVEL`, *fails* when its upper bound is below it, and is *undecided* else. The
figures draw the refused samples apart (panel D) and the distribution of
``min_funnel_margin`` of each cell's levels (panels E-H).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from auv_ppc.report import Report
from studies.kpis import HELD, NOT_HELD, REFUSED, outcome, summarise, wilson
from studies.spec import Study

if TYPE_CHECKING:
    from studies.store import StudyStore

#: the paper's law with the fix is run this long: the loop's chatter stiffens as the funnels
#: close (mu = 0.1 1/s), and a run costs ~2 s of CPU over 30 s but ~35 s over 60 s and
#: ~135 s over 500 s, which the report's budget (~35 min on 2 shared cores) cannot buy for
#: hundreds of samples
FIX_HORIZON = 30.0
#: the dashboard's "Try the fix" (web/sentences.py SWAY_FIX)
FIX = {"controller.gains.K2": 1200.0, "controller.gains.delta": 0.02}
DEMOS = ("demo-sinusoid", "demo-circle", "demo-figure-eight")
MASS_ERRORS = (0.1, 0.3, 0.5)
CURRENT_SPEEDS = (0.0, 0.25, 0.5, 0.75, 1.0)
GM_SIGMAS = (0.05, 0.1, 0.2)
GM_MEAN = {"mean_speed": 0.2, "mean_direction": math.pi / 2, "time_constant": 30.0}

#: samples per cell (a mass range, a current speed, a Gauss-Markov sigma, the offset cloud)
SAMPLES = {
    "demo": {"mass": 40, "current": 30, "gauss_markov": 30, "offset": 80},
    "fix": {"mass": 30, "current": 15, "gauss_markov": 15, "offset": 30},
}
#: the initial offsets are drawn within this share of the x and y funnels' start
OFFSET_SHARE = 0.95
QUICK_SAMPLES = 3
QUICK_DURATION = 5.0


@dataclass
class Cell:
    """One study of the report: a kind of perturbation on one base scenario."""

    base: str  # the base's label: a demo preset's name or "paper-fix"
    kind: str  # mass, current, gauss_markov, offset
    label: str
    study: Study
    grid: str | None = None  # the grid axis the figure and table split the samples by
    spec_file: str = ""
    rows: list[tuple[int, dict[str, Any], dict[str, Any]]] = field(default_factory=list)


def _bases(duration: float | None) -> list[tuple[str, str, dict[str, Any]]]:
    """(label, preset, base overrides) of each base scenario."""
    out: list[tuple[str, str, dict[str, Any]]] = []
    for p in DEMOS:
        out.append((p, p, {} if duration is None else {"duration": duration}))
    out.append(("paper-fix", "paper-case-1", {**FIX, "duration": duration or FIX_HORIZON}))
    return out


def _funnel_box(preset: str, overrides: dict[str, Any]) -> tuple[tuple[float, float], tuple[float, float]]:
    """The initial positions (x, y) within 95 % of the funnel's start around eta_d(0)."""
    from sim_core.presets import load_preset, with_overrides
    from sim_core.simulate import simulate

    sc = with_overrides(load_preset(preset), {**overrides, "duration": 0.01})
    d = simulate(sc).data
    xd, yd = float(d["x_d"][0]), float(d["y_d"][0])
    fx, fy = sc.funnel.x, sc.funnel.y
    k = OFFSET_SHARE
    return (xd - k * fx.elow0, xd + k * fx.ebar0), (yd - k * fy.elow0, yd + k * fy.ebar0)


def cells(quick: bool = False, duration: float | None = None) -> list[Cell]:
    if quick and duration is None:
        duration = QUICK_DURATION
    out: list[Cell] = []
    for label, preset, over in _bases(duration):
        n = SAMPLES["fix" if label == "paper-fix" else "demo"]
        if quick:
            n = dict.fromkeys(n, QUICK_SAMPLES)

        def study(
            name: str,
            axes: dict[str, Any],
            samples: int,
            extra: dict[str, Any] | None = None,
            label: str = label,
            preset: str = preset,
            over: dict[str, Any] = over,
        ) -> Study:
            return Study.model_validate(
                {
                    "name": f"robustness {label} {name}",
                    "base": {"preset": preset, "set": {**over, **(extra or {})}},
                    "axes": axes,
                    "samples": samples,
                    "seed": 11,
                }
            )

        for a in MASS_ERRORS:
            axes = {f"vehicle.mass_scale.{i}": {"uniform": [1 - a, 1 + a]} for i in range(3)}
            out.append(Cell(label, "mass", f"mass +-{a:.0%}", study(f"mass {a:.0%}", axes, n["mass"])))
        cur = {"disturbance": {"kind": "current", "speed": 0.0, "direction": 0.0}}
        axes = {
            "disturbance.speed": {"grid": list(CURRENT_SPEEDS)},
            "disturbance.direction": {"uniform": [-math.pi, math.pi]},
        }
        out.append(
            Cell(
                label,
                "current",
                "steady current",
                study("steady current", axes, n["current"], cur),
                grid="disturbance.speed",
            )
        )
        gm = {"disturbance": {"kind": "gauss-markov", **GM_MEAN, "sigma": GM_SIGMAS[0]}}
        axes = {"disturbance.sigma": {"grid": list(GM_SIGMAS)}}
        out.append(
            Cell(
                label,
                "gauss_markov",
                "Gauss-Markov current",
                study("gauss-markov current", axes, n["gauss_markov"], gm),
                grid="disturbance.sigma",
            )
        )
        (x0, x1), (y0, y1) = _funnel_box(preset, over)
        axes = {"initial.eta.0": {"uniform": [x0, x1]}, "initial.eta.1": {"uniform": [y0, y1]}}
        out.append(Cell(label, "offset", "initial offset", study("initial offset", axes, n["offset"])))
    return out


# --- numbers from the stored rows ---------------------------------------------------------------

Row = tuple[int, dict[str, Any], dict[str, Any]]

#: the verdict rule every verdict of the report follows (stated in it: :func:`rule_text`): a
#: cell *holds* when the Wilson 95 % lower bound of its fraction held is at least HOLD_LEVEL,
#: *fails* when the upper bound is below it, and is *undecided* (its samples cannot tell) else
HOLD_LEVEL = 0.95
HOLDS, FAILS, UNDECIDED = "holds", "fails", "undecided"
VERDICTS = (HOLDS, FAILS, UNDECIDED)
#: why a sample that ran did not hold, in words (sim_core/outcome.py's causes)
CAUSE_WORDS = {
    "funnel_exit": "an error reached its funnel's bound",
    "sway_mismatch": "the sway mismatch reached K2",
    "step_underflow": "the integrator's step fell below its least: the loop too stiff to follow",
    "step_budget": "the integrator used up its step budget",
    "non_finite": "the state became NaN or infinite",
    "completed": "it ran to its end on a funnel's bound",
}


def tally(rows: list[Row]) -> dict[str, Any]:
    """Samples, refused (status invalid: not run), run, held, not held, the fraction held of
    those run and its Wilson 95 % interval, the end causes of the runs, the verdict
    (:func:`verdict`) and the ``min_funnel_margin`` of each run that has one. The counts are
    studies.kpis.summarise's, as `auv-ppc study show`, REST and the dashboard give them."""
    s = summarise(k for _, _, k in rows)
    lo, hi = s["fraction_held_ci95"]
    margins = [
        float(k["min_funnel_margin"])
        for _, _, k in rows
        if outcome(k) != REFUSED and isinstance(k.get("min_funnel_margin"), int | float)
    ]
    return {
        "samples": s["samples"],
        "refused": s["refused"],
        "run": s["run"],
        "held": s["held"],
        "not_held": s["not_held"],
        "fraction": s["fraction_held"],
        "ci": (lo, hi),
        "causes": s["end_causes"],
        "verdict": verdict(s["run"], (lo, hi)),
        "margins": margins,
    }


def verdict(run: int, ci: tuple[float, float]) -> str | None:
    """The rule's verdict on a cell of ``run`` samples run with this Wilson interval: holds
    (lower bound >= HOLD_LEVEL), fails (upper bound < HOLD_LEVEL) or undecided; None when no
    sample ran."""
    if run == 0:
        return None
    if ci[0] >= HOLD_LEVEL:
        return HOLDS
    if ci[1] < HOLD_LEVEL:
        return FAILS
    return UNDECIDED


def samples_to_hold(level: float = HOLD_LEVEL) -> int:
    """The fewest samples, every one held, whose Wilson lower bound reaches ``level``."""
    n = 1
    while wilson(n, n)[0] < level:
        n += 1
    return n


def rule_text() -> str:
    """The verdict rule, as the report states it."""
    return (
        f"**The rule of every verdict here.** A cell *{HOLDS}* when the lower bound of the Wilson "
        f"95 % interval of its fraction held is at least {_pct(HOLD_LEVEL)}; it *{FAILS}* when the "
        f"interval's upper bound is below {_pct(HOLD_LEVEL)}; else it is *{UNDECIDED}*: its samples "
        f"cannot tell (even with every sample held, the lower bound reaches {_pct(HOLD_LEVEL)} "
        f"only from {samples_to_hold()} samples run). The verdicts use the bounds unrounded; "
        "they are printed to the percent."
    )


def _split(cell: Cell) -> list[tuple[str, list[Row]]]:
    """The cell's rows by grid value (or all together), labelled for the table."""
    if cell.grid is None:
        return [(cell.label, cell.rows)]
    groups: dict[Any, list[Row]] = {}
    for row in cell.rows:
        groups.setdefault(row[1][cell.grid], []).append(row)
    unit = "m/s"
    name = "speed" if cell.kind == "current" else "sigma"
    return [(f"{cell.label}, {name} {v:g} {unit}", groups[v]) for v in sorted(groups)]


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _values(rows: list[Row], key: str, held_only: bool = True) -> list[float]:
    """``key`` of the rows that held (``held_only``) or that ran, where it is a number."""
    want = (HELD,) if held_only else (HELD, NOT_HELD)
    return [float(k[key]) for _, _, k in rows if outcome(k) in want and isinstance(k.get(key), int | float)]


def _quantile(vs: list[float], p: float) -> float | None:
    import numpy as np

    return None if not vs else float(np.quantile(np.asarray(vs, dtype=float), p))


def _g(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def _q(rows: list[Row], key: str, p: float = 0.5) -> str:
    return _g(_quantile(_values(rows, key), p))


def table(cs: list[Cell]) -> list[str]:
    out = [
        "| perturbation | samples | refused | held / run | fraction held | Wilson 95 % | end causes | "
        "median iae_norm (held) | median max abs tau_u / tau_r after 1 s (held) | "
        "min_funnel_margin q05 / median (run) | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cs:
        for label, rows in _split(c):
            t = tally(rows)
            causes = ", ".join(f"{k} {v}" for k, v in t["causes"].items())
            lo, hi = t["ci"]
            margin = f"{_g(_quantile(t['margins'], 0.05))} / {_g(_quantile(t['margins'], 0.5))}"
            out.append(
                f"| {label} | {t['samples']} | {t['refused']} | {t['held']} / {t['run']} | "
                f"{_pct(t['fraction'])} | {_pct(lo)} - {_pct(hi)} | {causes} | {_q(rows, 'iae_norm')} | "
                f"{_q(rows, 'max_abs_tau_u_after_1s')} / {_q(rows, 'max_abs_tau_r_after_1s')} | "
                f"{margin} | {t['verdict'] or '-'} |"
            )
    return out


# --- figures ------------------------------------------------------------------------------------

#: panel D's markers: each outcome its own, refused samples (not run) apart
OUTCOME_STYLE = {
    HELD: ("o", "C0", "held"),
    NOT_HELD: ("x", "C3", "not held"),
    REFUSED: ("s", "0.55", "refused (not run)"),
}


def _by_level(c: Cell) -> list[tuple[str, list[Row]]]:
    """A cell's rows by its grid's levels (``_split``), each labelled by its level alone."""
    if c.grid is None:
        return [(c.label, c.rows)]
    groups: dict[float, list[Row]] = {}
    for row in c.rows:
        groups.setdefault(float(row[1][c.grid]), []).append(row)
    return [(f"{v:g} m/s", groups[v]) for v in sorted(groups)]


def ecdf(ax: Any, groups: list[tuple[str, list[Row]]], title: str) -> None:
    """The empirical distribution of ``min_funnel_margin`` over the samples run of each group,
    a line at 0 (the funnel's bound: below it, out)."""
    import numpy as np

    for label, rows in groups:
        m = np.sort(np.asarray(tally(rows)["margins"], dtype=float))
        if m.size:
            y = np.arange(1, m.size + 1) / m.size
            ax.step(
                np.concatenate([[m[0]], m]),
                np.concatenate([[0.0], y]),
                where="post",
                label=f"{label} (n = {m.size})",
            )
    ax.axvline(0.0, color="k", lw=0.8, ls=":")
    ax.set(
        xlabel="min funnel margin (share of its width; < 0: out)",
        ylabel="fraction of samples run <= x",
        title=title,
        ylim=(-0.02, 1.02),
    )
    ax.legend(fontsize=7)


def figure(base: str, cs: list[Cell], out_dir: Path) -> str:
    """The base's figure (:func:`draw`) as ``fig-BASE.png`` in ``out_dir``; its file name."""
    fig = draw(base, cs)
    name = f"fig-{base}.png"
    fig.savefig(out_dir / name, dpi=80)
    return name


def draw(base: str, cs: list[Cell]) -> Any:
    """The base's figure (a matplotlib Figure): the fraction held of the samples run against
    each perturbation (A-C), the initial positions by outcome, refused apart (D), and below
    each the distribution of ``min_funnel_margin`` (E-H)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(18, 8.4))
    FigureCanvasAgg(fig)
    grid = fig.subplots(2, 4)
    axs = grid[0]

    def bars(ax: Any, xs: list[float], rows_by_x: list[list[Any]], xlabel: str, title: str) -> None:
        fr, lo, hi = [], [], []
        for rows in rows_by_x:
            t = tally(rows)
            f = t["fraction"] if t["fraction"] is not None else float("nan")
            fr.append(f)
            lo.append(f - t["ci"][0])
            hi.append(t["ci"][1] - f)
        ax.errorbar(xs, fr, yerr=[lo, hi], fmt="o-", capsize=4)
        ax.axhline(HOLD_LEVEL, color="k", lw=0.8, ls=":")
        ax.set(
            xlabel=xlabel, ylabel="fraction held of those run (Wilson 95 %)", title=title, ylim=(-0.05, 1.05)
        )

    mass = [c for c in cs if c.kind == "mass"]
    bars(axs[0], [100 * e for e in MASS_ERRORS], [c.rows for c in mass], "mass error +- (%)", "A  mass error")
    ecdf(grid[1][0], [(c.label, c.rows) for c in mass], "E  margins: mass error")
    for ax, low, kind, xlabel, title in (
        (axs[1], grid[1][1], "current", "current speed (m/s), direction uniform", "B  steady current"),
        (
            axs[2],
            grid[1][2],
            "gauss_markov",
            f"Gauss-Markov sigma (m/s), mean {GM_MEAN['mean_speed']:g} m/s",
            "C  Gauss-Markov current",
        ),
    ):
        (c,) = [c for c in cs if c.kind == kind]
        assert c.grid is not None
        levels = _by_level(c)
        xs = sorted({float(row[1][c.grid]) for row in c.rows})
        bars(ax, xs, [rows for _, rows in levels], xlabel, title)
        ecdf(low, levels, f"{'FG'[kind == 'gauss_markov']}  margins: {title[3:]}")
    (c,) = [c for c in cs if c.kind == "offset"]
    ax = axs[3]
    for result, (marker, colour, name) in OUTCOME_STYLE.items():
        pts = [(v["initial.eta.0"], v["initial.eta.1"]) for _, v, k in c.rows if outcome(k) == result]
        if pts:
            filled = "none" if result == REFUSED else colour
            ax.plot(
                [p[0] for p in pts],
                [p[1] for p in pts],
                marker,
                ls="",
                color=colour,
                mfc=filled,
                ms=4,
                label=f"{name}: {len(pts)}",
            )
    ax.set(xlabel="initial x (m)", ylabel="initial y (m)", title="D  initial position (within the funnel)")
    ax.legend(fontsize=8)
    ecdf(grid[1][3], [(c.label, c.rows)], "H  margins: initial offset")
    fig.suptitle(
        f"{base}: fraction held of the samples run (dotted: {_pct(HOLD_LEVEL)}), refused samples "
        "apart; below, the distribution of min_funnel_margin"
    )
    fig.tight_layout()
    return fig


# --- the report ---------------------------------------------------------------------------------


def _levels(cs: list[Cell]) -> list[tuple[Cell, str, dict[str, Any]]]:
    """Every level of every cell (a mass range, a current speed...), with its tally."""
    return [(c, label, tally(rows)) for c in cs for label, rows in _split(c)]


def _count_verdicts(ts: list[dict[str, Any]]) -> dict[str, int]:
    counts = dict.fromkeys(VERDICTS, 0)
    for t in ts:
        if t["verdict"] is not None:
            counts[t["verdict"]] += 1
    return counts


def _verdict_words(counts: dict[str, int], total: int) -> str:
    """ "holds in 2 of 12 cells, fails in 3 and is undecided in 7" """
    return (
        f"{HOLDS} in {counts[HOLDS]} of {total} cell{'s' if total != 1 else ''}, "
        f"{FAILS} in {counts[FAILS]} and is {UNDECIDED} in {counts[UNDECIDED]}"
    )


def _headline(base: str, cs: list[Cell]) -> str:
    levels = _levels(cs)
    ts = [t for _, _, t in levels]
    counts = _count_verdicts(ts)
    said = f"- **{base}**: by the rule, the claim {_verdict_words(counts, sum(counts.values()))}."
    refused = sum(t["refused"] for t in ts)
    if refused:
        said += f" {refused} sample{'s' if refused != 1 else ''} refused (not run)."
    parts = [
        f"{label}: {_pct(t['fraction'])} ({_pct(t['ci'][0])} - {_pct(t['ci'][1])}, {t['verdict']})"
        for _, label, t in levels
        if t["run"] and t["held"] < t["run"]
    ]
    if not parts:
        return said + " Every sample that ran held, in every cell."
    return (
        said
        + " Where a sample that ran did not hold (fraction held, Wilson 95 %, verdict): "
        + "; ".join(parts)
        + "."
    )


def _median_wall(cs: list[Cell]) -> float | None:
    return _quantile([v for c in cs for v in _values(c.rows, "wall_s", held_only=False)], 0.5)


def render(cs: list[Cell], figs: dict[str, str], quick: bool, duration: float | None) -> str:
    from sim_core.presets import load_preset

    L = ["# Robustness: how far the funnels hold\n"]
    L.append(
        "Generated by `auv-ppc robustness` (this file, the figures and [specs/](specs) beside it) "
        "from the KPIs the study engine stored. Every sample is *held* (it ran to its end with "
        "every error inside its funnel: `held`, studies/kpis.py), *not held* (it ran, and did not "
        "hold) or *refused* (its values make no valid Scenario, e.g. an initial error outside its "
        "funnel, so it did not run). A fraction held is over the samples that ran, with the "
        "refused count beside it, as `auv-ppc study show`, the REST API and the dashboard give "
        "it. The interval is Wilson's 95 % score interval on the samples run.\n"
    )
    L.append(rule_text() + "\n")
    if quick or duration is not None:
        L.append(
            f"**Check mode: {QUICK_SAMPLES if quick else 'the report' + chr(39) + 's'} samples a cell, "
            f"runs of {duration or QUICK_DURATION:g} s: not the report's numbers.**\n"
        )
    L.append("## What was run\n")
    for label, preset, over in _bases(duration if (quick or duration) else None):
        sc = load_preset(preset)
        horizon = over.get("duration", sc.duration)
        wall = _median_wall([c for c in cs if c.base == label])
        took = (
            "" if wall is None else f"; a sample took a median of {wall:.3g} s to integrate here (`wall_s`)"
        )
        if label == "paper-fix":
            gains = ", ".join(f"{k.rsplit('.', 1)[-1]} = {v:g}" for k, v in FIX.items())
            L.append(
                f"- **paper-fix**: preset `{preset}` (the paper's law, Case 1 as printed) with the "
                f"dashboard's fix {gains}, over {horizon:g} s, not the preset's {sc.duration:g} s "
                f"(the cost of a run of the paper's law grows as its funnels close{took}). Its "
                "steady current and Gauss-Markov cells replace the paper's disturbance (49)."
            )
        else:
            full = (
                f"its full horizon, {horizon:g} s"
                if horizon == sc.duration
                else f"{horizon:g} s of its {sc.duration:g} s"
            )
            L.append(f"- **{label}**: preset `{preset}` over {full}{took}.")
    L.append(
        "- Mass error: `vehicle.mass_scale.0/1/2` each drawn uniformly in [1 - a, 1 + a] (the "
        "controller's estimates start from the nominal masses). Steady current: speed on the grid, "
        "direction uniform in [-pi, pi]. Gauss-Markov current: mean "
        f"{GM_MEAN['mean_speed']:g} m/s toward +y, time constant {GM_MEAN['time_constant']:g} s, "
        "sigma on the grid, a fresh seed per sample. Initial offset: x(0), y(0) uniform within "
        f"{_pct(OFFSET_SHARE)} of the x and y funnels' start around eta_d(0), heading as in the "
        "preset.\n"
    )
    L.append("## Headline\n")
    for base in dict.fromkeys(c.base for c in cs):
        L.append(_headline(base, [c for c in cs if c.base == base]))
    L.append("")
    L += claim(cs)
    for base in dict.fromkeys(c.base for c in cs):
        mine = [c for c in cs if c.base == base]
        L.append(f"## {base}\n")
        L += table(mine)
        L.append(f"\n![{figs[base]}]({figs[base]})\n")
    L.append("## The study specs\n")
    L.append(
        "Each cell is one study; `auv-ppc study run specs/NAME.json` runs it again (same seed, same "
        "samples, same KPIs) and `auv-ppc study show ID` summarises it:\n"
    )
    for c in cs:
        L.append(
            f"- {c.base}, {c.label}: [specs/{c.spec_file}](specs/{c.spec_file}), {c.study.n_samples} samples"
        )
    return "\n".join(L) + "\n"


def _range(fracs: list[float]) -> str:
    lo, hi = min(fracs), max(fracs)
    return _pct(lo) if lo == hi else f"{_pct(lo)} to {_pct(hi)}"


def _names(names: list[str]) -> str:
    return ", ".join(names) if names else "none"


def claim(cs: list[Cell]) -> list[str]:
    """How far the claim goes, every sentence computed from the rows: the fraction held at
    each level of each perturbation from the worst base to the best with each base's verdict,
    the verdicts counted, the least perturbation of each kind at which a base fails, why the
    samples that ran did not hold, and the inputs where the paper's law held."""
    by_label: dict[str, list[tuple[str, dict[str, Any]]]] = {}
    for c, label, t in _levels(cs):
        by_label.setdefault(label, []).append((c.base, t))
    L = [
        "**How far the paper's claim goes here.** The paper claims that the funnels hold whatever "
        "the (bounded) mass error and disturbance, from any initial error inside the funnel. Over "
        "the ranges sampled, the fraction held of the samples run, from the worst base to the best, "
        "and each base's verdict by the rule:\n"
    ]
    for label, per_base in by_label.items():
        fr = [t["fraction"] for _, t in per_base if t["fraction"] is not None]
        verdicts = "; ".join(
            f"{v} in {_names([b for b, t in per_base if t['verdict'] == v])}"
            for v in VERDICTS
            if any(t["verdict"] == v for _, t in per_base)
        )
        L.append(
            f"- {label}: {_range(fr) if fr else 'no sample ran'}" + (f" ({verdicts})" if verdicts else "")
        )
    levels = _levels(cs)
    counts = _count_verdicts([t for _, _, t in levels])
    everywhere = _verdict_words(counts, sum(counts.values()))
    L.append(f"\nBy the rule, over every base and level, the claim {everywhere}.")
    first_fail: list[str] = []
    for kind in dict.fromkeys(c.kind for c in cs):
        failing = [(label, c.base) for c, label, t in levels if c.kind == kind and t["verdict"] == FAILS]
        if not failing:
            continue
        order = [label for c, label, _ in levels if c.kind == kind]
        least = min(failing, key=lambda lb: order.index(lb[0]))[0]
        bases = [b for label, b in failing if label == least]
        first_fail.append(f"{least} ({_names(bases)})")
    if first_fail:
        L.append("The least perturbation of each kind at which a base fails: " + "; ".join(first_fail) + ".")
    else:
        L.append("No base fails at any level.")
    not_held = sum(t["not_held"] for _, _, t in levels)
    ended: dict[str, int] = {}
    for c in cs:
        for _, _, k in c.rows:
            if outcome(k) == NOT_HELD:
                ended[str(k.get("end_cause"))] = ended.get(str(k.get("end_cause")), 0) + 1
    if not_held:
        why = "; ".join(
            f"{n} `{cause}` ({CAUSE_WORDS.get(cause, cause)})"
            for cause, n in sorted(ended.items(), key=lambda x: -x[1])
        )
        one = not_held == 1
        L.append(f"Of the {not_held} sample{'' if one else 's'} that ran and did not hold: {why}.")
    exits = [
        k for c in cs for _, _, k in c.rows if outcome(k) == NOT_HELD and k.get("end_cause") == "funnel_exit"
    ]
    inside = [
        k for k in exits if isinstance(k.get("min_funnel_margin"), int | float) and k["min_funnel_margin"] > 0
    ]
    if inside:
        L.append(
            f"Of the {len(exits)} `funnel_exit` samples, {len(inside)} have a `min_funnel_margin` above 0: "
            "the margins drawn (panels E-H) do not show how near those samples came to leaving."
        )
    refused = [(c.base, c.label, t["refused"]) for c, _, t in levels if t["refused"]]
    if refused:
        where = "; ".join(f"{b}, {label}: {n}" for b, label, n in refused)
        L.append(f"Refused (not run, in no fraction): {sum(n for *_, n in refused)} samples ({where}).")
    fix_r = [v for c in cs if c.base == "paper-fix" for v in _values(c.rows, "max_abs_tau_r_after_1s")]
    demo_r = [v for c in cs if c.base != "paper-fix" for v in _values(c.rows, "max_abs_tau_r_after_1s")]
    if fix_r:
        horizon = next(c.study.base_scenario().duration for c in cs if c.base == "paper-fix")
        said = (
            f"Where the paper's law (paper-fix, over {horizon:g} s) held, its max |tau_r| after the "
            f"first second has a median of {_g(_quantile(fix_r, 0.5))} N m (from {_g(min(fix_r))} to "
            f"{_g(max(fix_r))})"
        )
        if demo_r:
            said += f"; where the demo presets held, {_g(_quantile(demo_r, 0.5))} N m"
        L.append(
            said + " (the tables' last column; 'held' says nothing of whether a thruster could give it)."
        )
    L.append(
        "\nThe paper's proof also assumes what a run does not have: unbounded, exactly applied "
        "inputs, and gains large enough for the disturbance met.\n"
    )
    return L


def write_specs(cs: list[Cell], spec_dir: Path) -> None:
    spec_dir.mkdir(parents=True, exist_ok=True)
    for c in cs:
        c.spec_file = (
            f"{c.base}-{c.kind}"
            + (f"-{c.label.split('-')[-1].strip('%')}" if c.kind == "mass" else "")
            + ".json"
        )
        text = json.dumps(c.study.model_dump(mode="json", exclude_defaults=True), indent=2)
        (spec_dir / c.spec_file).write_text(text + "\n")


def plan(out_dir: Path, quick: bool, duration: float | None, workers: int | None) -> Report[None]:
    """The report's cells (a few short samples each ``quick``; every run ``duration`` s if
    given), their specs written to ``out_dir/specs``; each cell's samples are read back into
    it. (``workers``: the engine's, which the report does not use otherwise.)"""
    cs = cells(quick, duration)
    write_specs(cs, out_dir / "specs")
    names = {c.study.id: f"{c.base} {c.label}" for c in cs}
    n = sum(c.study.n_samples for c in cs)
    step = max(1, n // 20)

    def said(sid: str, index: int, values: Any, kpis: dict[str, Any], stored: int, total: int) -> None:
        if stored % step == 0 or stored == total:
            print(f"[{stored}/{total}] {names[sid]} #{index}: {kpis['status']}", flush=True)

    def read(store: StudyStore) -> None:
        for c in cs:
            c.rows = list(store.samples(c.study.id))

    def text(_: None) -> str:
        figs = {
            base: figure(base, [c for c in cs if c.base == base], out_dir)
            for base in dict.fromkeys(c.base for c in cs)
        }
        return render(cs, figs, quick, duration)

    return Report("robustness.md", [c.study for c in cs], said, read, text)


# --- the tuning finding (issue 11, item 4) ------------------------------------------------------

FIX_GAINS = {"controller.gains.K2": 1200.0, "controller.gains.delta": 0.02}
#: the variant of the printed gains in the tuning table
PRINTED = "printed (K2 = 50, delta = 1)"
#: the tuned gains are run this long too, to see whether they outlast the search's horizon
CHECK_HORIZON = 120.0


def tuning_main(spec_path: Path, result_path: Path, out_dir: Path, store_path: Path, workers: int = 2) -> int:
    """docs/tuning/tuning.md: the printed gains, the fix and the tuned gains (``result_path``:
    `auv-ppc tune`'s JSON output) on both paper cases over the spec's horizon, run as studies."""
    from studies.batch import run_studies
    from studies.engines import LocalEngine
    from studies.store import StudyStore
    from studies.tune import TuneSpec

    spec_text = spec_path.read_text()
    spec = TuneSpec.model_validate_json(spec_text)
    result = json.loads(result_path.read_text())
    best = result["best"]["params"]
    variants = {PRINTED: {}, "fix (K2 = 1200, delta = 0.02)": FIX_GAINS, "tuned": best}
    studies: dict[tuple[str, int], Study] = {}
    for name, gains in variants.items():
        for i, base in enumerate(spec.scenarios):
            studies[(name, i)] = Study.model_validate(
                {
                    "name": f"tuning {name} {base.preset}",
                    "base": {"preset": base.preset, "set": {**base.set, **gains}},
                    "vary_seeds": False,
                }
            )
    checks = [
        Study.model_validate(
            {
                "name": f"tuning check {base.preset}",
                "base": {"preset": base.preset, "set": {**base.set, **best, "duration": CHECK_HORIZON}},
                "vary_seeds": False,
            }
        )
        for base in spec.scenarios
    ]
    engine = LocalEngine(workers)
    engine.start()
    with StudyStore(store_path) as store:
        try:
            run_studies([*studies.values(), *checks], store, engine)
        finally:
            engine.close()
        kp = {key: next(store.samples(s.id))[2] for key, s in studies.items()}
        longer = [(base.preset, next(store.samples(s.id))[2]) for base, s in zip(spec.scenarios, checks)]
    text = tuning_text(spec, spec_path, spec_text, result, kp, longer, out_dir)
    (out_dir / "tuning.md").write_text(text)
    print(f"wrote {out_dir / 'tuning.md'}")
    return 0


#: the tuner's objectives in words (the title's "the gains of least ...")
OBJECTIVE_WORDS = {
    "iae_norm": "IAE",
    "int_tau_u_sq": "surge input energy",
    "int_tau_r_sq": "yaw input energy",
    "input_energy": "input energy",
}
#: a case's KPIs by (gains variant, case index), as tuning_main runs them
CaseKpis = dict[tuple[str, int], dict[str, Any]]


def _horizon(base: Any) -> float:
    """A tuning case's horizon: its ``duration`` override, else its preset's."""
    from sim_core.presets import load_preset

    d = base.set.get("duration")
    return float(d) if d is not None else float(load_preset(base.preset).duration)


def tuning_title(spec: Any, kp: CaseKpis, longer: list[tuple[str | None, dict[str, Any]]]) -> str:
    """The title, by a rule the report states: the tuned gains are called gains "that hold"
    the cases only if every case held over the search's horizon; the longer check (and the
    presets' own horizon) says how far beyond that they hold."""
    from sim_core.presets import load_preset

    names = [b.preset for b in spec.scenarios]
    horizon = _horizon(spec.scenarios[0])
    full = max(float(load_preset(b.preset).duration) for b in spec.scenarios)
    failed = [names[i] for i in range(len(names)) if not kp[("tuned", i)]["held"]]
    cases = " and ".join(names)
    if failed:
        return (
            f"Tuning: the tuned gains do not hold {' and '.join(failed)} even over the search's {horizon:g} s"
        )
    least = OBJECTIVE_WORDS.get(spec.objective, spec.objective)
    stops = [f"{p} stops at {k['t_end']:.3g} s" for p, k in longer if not k["held"]]
    if stops:
        return (
            f"Tuning: the gains of least {least} found hold {cases} over the search's {horizon:g} s "
            f"but not over {CHECK_HORIZON:g} s ({'; '.join(stops)}), so not over the cases' {full:g} s"
        )
    beyond = "" if CHECK_HORIZON >= full else f"; the cases' {full:g} s were not run"
    return f"Tuning: the gains of least {least} found hold {cases} over {CHECK_HORIZON:g} s{beyond}"


def tuning_text(
    spec: Any,
    spec_path: Path,
    spec_text: str,
    result: dict[str, Any],
    kp: CaseKpis,
    longer: list[tuple[str | None, dict[str, Any]]],
    out_dir: Path,
) -> str:
    """docs/tuning/tuning.md's text from the tune's result and the KPIs of its cases (every
    sentence with a number or a verdict computed from them)."""
    horizon = _horizon(spec.scenarios[0])
    best = result["best"]["params"]
    L = [f"# {tuning_title(spec, kp, longer)}\n"]
    L.append(
        "The title's rule: the tuned gains are said to hold the cases only if every case held "
        "(every funnel to the end: `held`) over the search's horizon; the longer run after the "
        "table says how far beyond it they hold.\n"
    )
    L.append(
        f"Found by `auv-ppc tune {spec_path} --workers 2 --out {out_dir}/tuned-paper-case-1.json` "
        f"({result['trials']} trials, {result['feasible']} feasible), over **{horizon:g} s**. Gains "
        f"that hold {horizon:g} s need not hold longer (K2 must outgrow the sway mismatch, which "
        "grows as the funnels close: docs/reproduction).\n"
    )
    limits = [
        f"max |{n}| after 1 s <= {v:g}"
        for n, v in (("tau_u", spec.limits.tau_u), ("tau_r", spec.limits.tau_r))
        if v
    ]
    constraint = (
        "No input limits were set: the only constraint was that every funnel holds in every case."
        if not limits
        else "Constraints: every funnel holds in every case, and " + ", ".join(limits) + "."
    )
    objective = OBJECTIVE_WORDS.get(spec.objective, spec.objective)
    L.append(f"Objective: **{objective}** (`{spec.objective}`), summed over the cases. {constraint}")
    printed = [k for (name, _), k in kp.items() if name == PRINTED]
    whole = [float(k["max_abs_tau_u"]) for k in printed if k.get("max_abs_tau_u") is not None]
    late = [
        float(k["max_abs_tau_u_after_1s"]) for k in printed if k.get("max_abs_tau_u_after_1s") is not None
    ]
    if spec.objective != "iae_norm" and whole and late:
        top, after = max(whole), max(late)
        L.append(
            f"With the printed gains max |tau_u| reaches {top:.3g} N over the whole run (its first "
            f"milliseconds) against {after:.3g} N after the first second: an input integral weighs "
            "that start with the rest."
        )
    L.append("")
    L.append(
        "| gains | case | held | iae_norm | max abs tau_u after 1 s (N) | "
        "max abs tau_r after 1 s (N m) | input energy |"
    )
    L.append("|---|---|---|---|---|---|---|")
    for (name, i), k in kp.items():
        energy = None
        if k.get("int_tau_u_sq") is not None and k.get("int_tau_r_sq") is not None:
            energy = k["int_tau_u_sq"] + k["int_tau_r_sq"]
        held = "yes" if k["held"] else f"no ({k['end_cause']} at {k['t_end']:.2f} s)"
        L.append(
            f"| {name} | {spec.scenarios[i].preset} | {held} | {_g(k.get('iae_norm'))} | "
            f"{_g(k.get('max_abs_tau_u_after_1s'))} | {_g(k.get('max_abs_tau_r_after_1s'))} | {_g(energy)} |"
        )
    L.append("\nThe tuned gains: " + ", ".join(f"`{p}` = {v:.6g}" for p, v in best.items()) + ".\n")
    outlast = []
    for preset, k in longer:
        if k["held"]:
            outlast.append(f"{preset} holds {CHECK_HORIZON:g} s")
        else:
            outlast.append(f"{preset} stops at {k['t_end']:.2f} s ({k['end_cause']})")
    L.append(
        f"**Beyond the search's horizon:** run for {CHECK_HORIZON:g} s, "
        + "; ".join(outlast)
        + ". docs/reproduction runs the fix (K2 = 1200, delta = 0.02) over the paper's horizon.\n"
    )
    L.append(
        "Run them: `auv-ppc run --scenario docs/tuning/tuned-paper-case-1.json` (Case 1, the horizon "
        "above; the file is `auv-ppc tune --out`'s Scenario). Not shipped as a preset: it is tuned "
        f"over {horizon:g} s only.\n"
    )
    L.append("## The TuneSpec\n")
    L.append(f"[{spec_path.name}]({spec_path.name}):\n\n```json\n{spec_text.strip()}\n```\n")
    return "\n".join(L) + "\n"


if __name__ == "__main__":  # python -m auv_ppc.robustness tuning SPEC RESULT OUT_DIR DB
    import sys

    if len(sys.argv) == 6 and sys.argv[1] == "tuning":
        spec, result, out, db = (Path(a) for a in sys.argv[2:6])
        raise SystemExit(tuning_main(spec, result, out, db))
    raise SystemExit(
        "usage: python -m auv_ppc.robustness tuning SPEC.json RESULT.json OUT_DIR STUDIES.sqlite3"
    )
