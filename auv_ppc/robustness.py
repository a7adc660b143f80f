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
runnable by ``auv-ppc study run``). Every number comes from the stored KPIs. A sample whose
values make no valid Scenario (e.g. an initial error outside its funnel, if the Scenario
refuses it) is stored by the engine with status ``invalid``: the report counts it as
refused, not run, and leaves it out of the fraction held.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from auv_ppc.report import Report
from studies.kpis import wilson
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
    k = 0.95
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


def tally(rows: list[tuple[int, dict[str, Any], dict[str, Any]]]) -> dict[str, Any]:
    """Samples, refused (status invalid: not run), run, held, the fraction held of those run
    and its Wilson 95 % interval, and the end causes of the runs."""
    refused = sum(1 for _, _, k in rows if k.get("status") == "invalid")
    ran = [k for _, _, k in rows if k.get("status") != "invalid"]
    held = sum(1 for k in ran if k.get("held"))
    causes: dict[str, int] = {}
    for k in ran:
        causes[str(k.get("end_cause"))] = causes.get(str(k.get("end_cause")), 0) + 1
    lo, hi = wilson(held, len(ran))
    return {
        "samples": len(rows),
        "refused": refused,
        "run": len(ran),
        "held": held,
        "fraction": held / len(ran) if ran else None,
        "ci": (lo, hi),
        "causes": dict(sorted(causes.items())),
    }


def _split(cell: Cell) -> list[tuple[str, list[tuple[int, dict[str, Any], dict[str, Any]]]]]:
    """The cell's rows by grid value (or all together), labelled for the table."""
    if cell.grid is None:
        return [(cell.label, cell.rows)]
    groups: dict[Any, list[tuple[int, dict[str, Any], dict[str, Any]]]] = {}
    for row in cell.rows:
        groups.setdefault(row[1][cell.grid], []).append(row)
    unit = "m/s"
    name = "speed" if cell.kind == "current" else "sigma"
    return [(f"{cell.label}, {name} {v:g} {unit}", groups[v]) for v in sorted(groups)]


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _q(rows: list[tuple[int, dict[str, Any], dict[str, Any]]], key: str, p: float = 0.5) -> str:
    import numpy as np

    vs = [k[key] for _, _, k in rows if k.get("held") and isinstance(k.get(key), int | float)]
    return "-" if not vs else f"{float(np.quantile(np.asarray(vs, dtype=float), p)):.3g}"


def table(cs: list[Cell]) -> list[str]:
    out = [
        "| perturbation | samples | refused | held / run | fraction held | Wilson 95 % | end causes | "
        "median iae_norm (held) | median max abs tau_u / tau_r after 1 s (held) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cs:
        for label, rows in _split(c):
            t = tally(rows)
            causes = ", ".join(f"{k} {v}" for k, v in t["causes"].items())
            lo, hi = t["ci"]
            out.append(
                f"| {label} | {t['samples']} | {t['refused']} | {t['held']} / {t['run']} | "
                f"{_pct(t['fraction'])} | {_pct(lo)} - {_pct(hi)} | {causes} | {_q(rows, 'iae_norm')} | "
                f"{_q(rows, 'max_abs_tau_u_after_1s')} / {_q(rows, 'max_abs_tau_r_after_1s')} |"
            )
    return out


# --- figures ------------------------------------------------------------------------------------


def figure(base: str, cs: list[Cell], out_dir: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 4, figsize=(18, 4.2))

    def bars(ax: Any, xs: list[float], rows_by_x: list[list[Any]], xlabel: str, title: str) -> None:
        fr, lo, hi = [], [], []
        for rows in rows_by_x:
            t = tally(rows)
            f = t["fraction"] if t["fraction"] is not None else float("nan")
            fr.append(f)
            lo.append(f - t["ci"][0])
            hi.append(t["ci"][1] - f)
        ax.errorbar(xs, fr, yerr=[lo, hi], fmt="o-", capsize=4)
        ax.set(xlabel=xlabel, ylabel="fraction held (Wilson 95 %)", title=title, ylim=(-0.05, 1.05))

    mass = [c for c in cs if c.kind == "mass"]
    bars(axs[0], [100 * e for e in MASS_ERRORS], [c.rows for c in mass], "mass error +- (%)", "A  mass error")
    for ax, kind, xlabel, title in (
        (axs[1], "current", "current speed (m/s), direction uniform", "B  steady current"),
        (axs[2], "gauss_markov", "Gauss-Markov sigma (m/s), mean 0.2 m/s", "C  Gauss-Markov current"),
    ):
        (c,) = [c for c in cs if c.kind == kind]
        assert c.grid is not None
        groups: dict[float, list[Any]] = {}
        for row in c.rows:
            groups.setdefault(float(row[1][c.grid]), []).append(row)
        xs = sorted(groups)
        bars(ax, xs, [groups[x] for x in xs], xlabel, title)
    (c,) = [c for c in cs if c.kind == "offset"]
    ax = axs[3]
    for held, style, name in ((True, "C0o", "held"), (False, "C3x", "not held")):
        pts = [(v["initial.eta.0"], v["initial.eta.1"]) for _, v, k in c.rows if bool(k.get("held")) == held]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, ms=4, label=name)
    ax.set(xlabel="initial x (m)", ylabel="initial y (m)", title="D  initial position (within the funnel)")
    ax.legend(fontsize=8)
    fig.suptitle(f"{base}: fraction of samples whose funnels all held to the end")
    fig.tight_layout()
    name = f"fig-{base}.png"
    fig.savefig(out_dir / name, dpi=80)
    plt.close(fig)
    return name


# --- the report ---------------------------------------------------------------------------------


def _headline(base: str, cs: list[Cell]) -> str:
    parts = []
    for c in cs:
        for label, rows in _split(c):
            t = tally(rows)
            if t["run"] and t["held"] < t["run"]:
                parts.append(f"{label}: {_pct(t['fraction'])} ({_pct(t['ci'][0])} - {_pct(t['ci'][1])})")
    if not parts:
        return f"- **{base}**: every sample run held, in every perturbation."
    return (
        f"- **{base}**: held in every sample except where listed (fraction held, Wilson 95 %): "
        + "; ".join(parts)
        + "."
    )


def render(cs: list[Cell], figs: dict[str, str], quick: bool, duration: float | None) -> str:
    from sim_core.presets import load_preset

    L = ["# Robustness: how far the funnels hold\n"]
    L.append(
        "Generated by `auv-ppc robustness` (this file, the figures and [specs/](specs) beside it) "
        "from the KPIs the study engine stored. A sample *holds* when it runs to its end with "
        "every error inside its funnel (`held`, studies/kpis.py). The interval is Wilson's 95 % "
        "score interval on the samples run; a sample the Scenario refuses (its values make no "
        "valid Scenario, e.g. an initial error outside its funnel) is counted as refused and not "
        "run.\n"
    )
    if quick or duration is not None:
        L.append(
            f"**Check mode: {QUICK_SAMPLES if quick else 'the report' + chr(39) + 's'} samples a cell, "
            f"runs of {duration or QUICK_DURATION:g} s: not the report's numbers.**\n"
        )
    L.append("## What was run\n")
    for label, preset, over in _bases(duration if (quick or duration) else None):
        sc = load_preset(preset)
        horizon = over.get("duration", sc.duration)
        if label == "paper-fix":
            L.append(
                f"- **paper-fix**: preset `{preset}` (the paper's law, Case 1 as printed) with the "
                f"dashboard's fix K2 = 1200, delta = 0.02, over {horizon:g} s (not 500 s: a run's cost "
                "grows ~20-fold from 30 s to 60 s as the funnels close and the chatter stiffens the "
                "loop; hundreds of 500 s samples would take hours on 2 shared cores). Its steady "
                "current and Gauss-Markov cells replace the paper's disturbance (49)."
            )
        else:
            L.append(f"- **{label}**: preset `{preset}` over its full horizon, {horizon:g} s.")
    L.append(
        "- Mass error: `vehicle.mass_scale.0/1/2` each drawn uniformly in [1 - a, 1 + a] (the "
        "controller's estimates start from the nominal masses). Steady current: speed on the grid, "
        "direction uniform in [-pi, pi]. Gauss-Markov current: mean 0.2 m/s toward +y, time "
        "constant 30 s, sigma on the grid, a fresh seed per sample. Initial offset: x(0), y(0) "
        "uniform within 95 % of the x and y funnels' start around eta_d(0), heading as in the "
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


def claim(cs: list[Cell]) -> list[str]:
    """How far the claim goes: the fraction held at each level of each perturbation, from the
    worst base to the best (the tables give each base's)."""
    levels: dict[str, list[float]] = {}
    for c in cs:
        for label, rows in _split(c):
            t = tally(rows)
            if t["fraction"] is not None:
                levels.setdefault(label, []).append(t["fraction"])
    L = [
        "**How far the paper's claim goes here.** The paper claims that the funnels hold whatever "
        "the (bounded) mass error and disturbance, from any initial error inside the funnel. Over "
        "the ranges sampled, the fraction of samples held, from the worst base to the best:\n"
    ]
    L += [f"- {label}: {_range(fr)}" for label, fr in levels.items()]
    L.append(
        "\nSo the claim holds here only for small perturbations, and not as a guarantee: where a "
        "fraction is below 100 % some samples left a funnel (`funnel_exit`) or the integrator "
        "could not follow the loop (`step_underflow`), although every sample started inside its "
        "funnel and every disturbance was bounded. The paper's proof also needs what a run does "
        "not have (unbounded, exactly applied inputs, and gains large enough for the disturbance "
        "met): the prescribed performance is a property of the closed loop with its gains, not "
        "of the funnel alone. The paper's own law is shown only with the fix and over "
        f"{FIX_HORIZON:g} s, and even where it holds its yaw input after the first second is "
        "thousands of N m (the tables' last column, and docs/reproduction), far beyond a "
        "plausible thruster: 'held' there says nothing about a real vehicle. The demo presets "
        "(wider funnels, softer gains: docs/demo-presets.md) are the cases that show what the "
        "law tolerates over a full horizon.\n"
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
    variants = {"printed (K2 = 50, delta = 1)": {}, "fix (K2 = 1200, delta = 0.02)": FIX_GAINS, "tuned": best}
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
    horizon = spec.scenarios[0].set.get("duration")
    L = ["# Tuning: the smallest-input gains that hold both paper cases\n"]
    L.append(
        f"Found by `auv-ppc tune {spec_path} --workers 2 --out {out_dir}/tuned-paper-case-1.json` "
        f"({result['trials']} trials, "
        f"{result['feasible']} feasible), over **{horizon:g} s**, not 500 s: a 500 s run of the paper's "
        "law with gains that hold costs ~135 s of CPU (the chatter stiffens the loop as the funnels "
        "close), and the search needs two a trial; the tuning budget (~20 min on 2 shared cores) "
        "bought 30 trials of 30 s. Gains that hold 30 s need not hold 500 s "
        "(K2 must outgrow the sway mismatch, which grows as the funnels close: docs/reproduction).\n"
    )
    L.append(
        "Objective: **input energy**, the integral of tau_u^2 + tau_r^2 summed over both cases (the "
        "tuner's objectives are iae_norm and input integrals; max |tau| after 1 s is a constraint "
        "there, not an objective). No input limits were set, only the constraint that every funnel "
        "holds in both cases. Note that the energy is dominated by the first milliseconds' peaks "
        "(1e10 N and more with the printed initial estimates), so it rewards gains that soften the "
        "start as much as the chatter after it.\n"
    )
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

        def g(v: Any) -> str:
            return "-" if v is None else f"{v:.3g}"

        L.append(
            f"| {name} | {spec.scenarios[i].preset} | {held} | {g(k.get('iae_norm'))} | "
            f"{g(k.get('max_abs_tau_u_after_1s'))} | {g(k.get('max_abs_tau_r_after_1s'))} | {g(energy)} |"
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
        + ". A longer search horizon (the budget did not allow it) would be needed for a 500 s "
        "finding; the fix (K2 = 1200, delta = 0.02) holds 500 s (docs/reproduction).\n"
    )
    L.append(
        "Run them: `auv-ppc run --scenario docs/tuning/tuned-paper-case-1.json` (Case 1, the horizon "
        "above; the file is `auv-ppc tune --out`'s Scenario). Not shipped as a preset: it is tuned "
        f"over {horizon:g} s only.\n"
    )
    L.append("## The TuneSpec\n")
    L.append(f"[{spec_path.name}]({spec_path.name}):\n\n```json\n{spec_text.strip()}\n```\n")
    (out_dir / "tuning.md").write_text("\n".join(L) + "\n")
    print(f"wrote {out_dir / 'tuning.md'}")
    return 0


if __name__ == "__main__":  # python -m auv_ppc.robustness tuning SPEC RESULT OUT_DIR DB
    import sys

    if len(sys.argv) == 6 and sys.argv[1] == "tuning":
        spec, result, out, db = (Path(a) for a in sys.argv[2:6])
        raise SystemExit(tuning_main(spec, result, out, db))
    raise SystemExit(
        "usage: python -m auv_ppc.robustness tuning SPEC.json RESULT.json OUT_DIR STUDIES.sqlite3"
    )
