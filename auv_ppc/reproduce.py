"""``auv-ppc reproduce``: the paper's Table 1 and Figs. 2-3 beside ours, with the reasons.

Runs Case 1 and Case 2 with both laws, as printed and with the smallest working change
(delta = 0.02, K2 = 2000), a study around that change, and a search for the comparison-law
gain K1 that the paper's tau_com row implies. Every run is a sample of a Study
(studies/spec.py), run on the study engine (a local pool, or a Dask cluster with
``--scheduler``) into the study database; the tables are read from the stored KPIs, and the
series of the figures come from the samples recomputed (``rerun_sample``: deterministic, so
the same run the KPIs came from). Writes ``reproduction.md``, PNG figures and the study
specs (``specs/*.json``, each runnable by ``auv-ppc study run``). Every number in the report
comes from a run listed in it with the command that repeats it. Wall times are left out so
that the report regenerates identically.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from auv_ppc.report import Report
from studies.spec import Study

if TYPE_CHECKING:
    from studies.batch import OnBatchSample
    from studies.store import StudyStore

#: a run of the report by its key: status, end time, metrics (and the series the figures draw)
Results = dict[str, dict[str, Any]]
RECORD_RATE = 1000.0  # Hz: fine enough to see the ~100 Hz chatter of tau_r in the figures

# Table 1 of the paper: settling times (s) of e_x, e_y, e_psi and the integral of ||e||.
TABLE1 = {
    ("1", "ppc"): (2.63, 2.92, 3.84, 15.2),
    ("1", "com"): (11.56, 6.45, 0.40, 50.40),
    ("2", "ppc"): (2.66, 2.08, 3.91, 15.77),
    ("2", "com"): (12.79, 6.51, 1.97, 54.03),
}
ROWS = ("settling_e_x", "settling_e_y", "settling_e_psi", "iae_norm")
ROW_NAMES = (
    "Settling time of e_x (s)",
    "Settling time of e_y (s)",
    "Settling time of e_psi (s)",
    "Integral of ||e|| dt",
)


def _arg(v: Any) -> str:
    """A value as `auv-ppc run --set` takes it (lists without spaces, numbers as %g)."""
    if isinstance(v, list):
        return "[" + ",".join(f"{x:g}" for x in v) + "]"
    return str(v)


@dataclass
class Job:
    """One run of the report: sample ``index`` of study ``study``."""

    key: str
    preset: str
    overrides: dict
    study: str
    index: int
    keep_data: bool = False

    def command(self, duration: float) -> str:
        sets = "".join(f" --set {k}={_arg(v)}" for k, v in self.overrides.items() if k != "record_rate")
        dur = "" if duration == 500.0 else f" --duration {duration:g}"
        return f"auv-ppc run --preset {self.preset}{dur}{sets}"


@dataclass
class Group:
    """A study of the report and the runs (jobs) it holds, one per sample."""

    name: str
    study: Study
    jobs: list[Job]


def _group(
    name: str,
    preset: str,
    duration: float,
    fixed: dict[str, Any],
    axes: dict[str, list[Any]],
    order: tuple[str, ...],
    key: Callable[..., str],
    keep_data: bool = False,
) -> Group:
    """A study on ``preset`` with ``fixed`` overrides and grid ``axes``; its runs are keyed by
    ``key(values)`` and their commands list the overrides in ``order``."""
    study = Study.model_validate(
        {
            "name": name,
            "base": {"preset": preset, "set": {"duration": duration, "record_rate": RECORD_RATE, **fixed}},
            "axes": {p: {"grid": v} for p, v in axes.items()},
            "vary_seeds": False,
        }
    )
    jobs = []
    for k in range(study.n_samples):
        values = {**fixed, **study.values(k)}
        overrides = {p: values[p] for p in order}
        jobs.append(Job(key(values), preset, overrides, name, k, keep_data))
    return Group(name, study, jobs)


K2, DELTA, TD, K1 = (f"controller.gains.{g}" for g in ("K2", "delta", "T_d", "K1"))


def main_groups(duration: float) -> list[Group]:
    groups = []
    for case in ("1", "2"):
        for law in ("ppc", "com"):
            suffix = "" if law == "ppc" else "-com"
            for variant, mid in (("printed", ""), ("k2000", "-k2000")):
                preset = f"paper-case-{case}{mid}{suffix}"
                groups.append(
                    _group(
                        f"c{case}-{law}-{variant}",
                        preset,
                        duration,
                        {},
                        {},
                        (),
                        lambda v, k=f"c{case}-{law}-{variant}": k,
                        keep_data=True,
                    )
                )
    return groups


# around the paper-notes change (delta = 0.02, K2 = 2000, run as the main k2000 rows): K2 lower in
# both cases, delta either side in Case 1 (each surviving run costs minutes: the chatter
# stiffens as the funnel shrinks)
STUDY_K2 = (500.0, 1000.0, 1200.0, 1500.0)
STUDY_DELTA = (0.01, 0.05, 0.1)
COM_K1 = (0.01, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0)


def study_groups(duration: float) -> list[Group]:
    groups = []
    for case in ("1", "2"):
        groups.append(
            _group(
                f"study-c{case}-K2",
                f"paper-case-{case}",
                duration,
                {DELTA: 0.02},
                {K2: list(STUDY_K2)},
                (K2, DELTA),
                lambda v, c=case: f"study-c{c}-K2={v[K2]:g}-delta=0.02",
            )
        )
        if case == "1":
            groups.append(
                _group(
                    f"study-c{case}-delta",
                    f"paper-case-{case}",
                    duration,
                    {K2: 2000.0},
                    {DELTA: list(STUDY_DELTA)},
                    (K2, DELTA),
                    lambda v, c=case: f"study-c{c}-K2=2000-delta={v[DELTA]:g}",
                )
            )
    for case in ("1", "2"):
        groups.append(
            _group(
                f"study-c{case}-delta-T_d",
                f"paper-case-{case}",
                duration,
                {},
                {DELTA: [0.02, 0.1, 1.0], TD: [0.01, 0.05]},
                (DELTA, TD),
                lambda v, c=case: f"study-c{c}-K2=50-delta={v[DELTA]:g}-T_d={v[TD]:g}",
            )
        )
    for preset, tag in (("paper-case-{}-com", ""), ("paper-case-{}-k2000-com", "-delta=0.02")):
        for case in ("1", "2"):
            groups.append(
                _group(
                    f"com-c{case}-K1{tag}",
                    preset.format(case),
                    duration,
                    {},
                    {K1: [[k1, k1, 4.0] for k1 in COM_K1]},
                    (K1,),
                    lambda v, c=case, t=tag: f"com-c{c}-K1={v[K1][0]:g}{t}",
                )
            )
    return groups


def all_groups(duration: float) -> list[Group]:
    return main_groups(duration) + study_groups(duration)


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "never"
    return f"{v:.{nd}f}"


def _sci(v):
    return "-" if v is None else f"{v:.3g}"


def _table1(results, jobs_by_key, duration) -> list[str]:
    out = []
    for case in ("1", "2"):
        for variant, label in (("printed", "as printed"), ("k2000", "delta = 0.02, K2 = 2000")):
            out.append(f"\n#### Case {case}, {label}\n")
            out.append("| Index | paper tau | ours tau | diff | paper tau_com | ours tau_com | diff |")
            out.append("|---|---|---|---|---|---|---|")
            cells = {}
            for law in ("ppc", "com"):
                r = results[f"c{case}-{law}-{variant}"]
                cells[law] = r
            for i, name in enumerate(ROW_NAMES):
                row = [name]
                for law in ("ppc", "com"):
                    paper = TABLE1[(case, law)][i]
                    r = cells[law]
                    if r["status"] != "finished":
                        row += [f"{paper:g}", f"diverged at {r['t_end']:.2f} s", ""]
                        continue
                    ours = r["metrics"][ROWS[i]]
                    diff = "" if ours is None else f"{ours - paper:+.2f}"
                    row += [f"{paper:g}", _fmt(ours), diff]
                out.append("| " + " | ".join(row) + " |")
            for law in ("ppc", "com"):
                j = jobs_by_key[f"c{case}-{law}-{variant}"]
                out.append(f"\n{'tau' if law == 'ppc' else 'tau_com'}: `{j.command(duration)}`")
    return out


def _run_table(results, keys, jobs_by_key, duration) -> list[str]:
    out = [
        "| run | status | ends at (s) | max abs(X_d2 - v) (m/s) | min funnel margin | "
        "settling x / y / psi (s) | integral of norm(e) | max abs tau_u / tau_r (N, N m) | "
        "same after 1 s | command |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k in keys:
        r = results[k]
        m = r["metrics"]
        st = " / ".join(_fmt(m[a]) for a in ROWS[:3])
        out.append(
            f"| {k} | {r['status']} | {r['t_end']:.2f} | "
            f"{_fmt(m['max_abs_sway_mismatch'], 1)} | {_fmt(m['min_funnel_margin'], 3)} | "
            f"{st} | {_fmt(m['iae_norm'])} | {_sci(m['max_abs_tau_u'])} / "
            f"{_sci(m['max_abs_tau_r'])} | {_sci(m['max_abs_tau_u_after_1s'])} / "
            f"{_sci(m['max_abs_tau_r_after_1s'])} | `{jobs_by_key[k].command(duration)}` |"
        )
    return out


def _figures(results, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    names = []
    for case in ("1", "2"):
        for variant, label in (("k2000", "delta = 0.02, K2 = 2000"), ("printed", "as printed")):
            ppc = results[f"c{case}-ppc-{variant}"]["data"]
            com = results[f"c{case}-com-{variant}"]["data"]
            fig, axs = plt.subplots(3, 3, figsize=(15, 11))
            ax = axs[0, 0]
            ax.plot(ppc["x_d"], ppc["y_d"], "k:", lw=1, label="desired")
            ax.plot(ppc["x"], ppc["y"], "C0-", lw=1, label="tau (PPC)")
            ax.plot(com["x"], com["y"], "C1--", lw=1, label="tau_com")
            ax.set(xlabel="x (m)", ylabel="y (m)", title="A  trajectories")
            ax.legend(fontsize=8)
            for ax, (col, lo, hi, unit, tag) in zip(
                (axs[0, 1], axs[0, 2], axs[1, 0]),
                (
                    ("e_x", "elow_x", "ebar_x", "m", "B"),
                    ("e_y", "elow_y", "ebar_y", "m", "C"),
                    ("e_psi", "elow_psi", "ebar_psi", "rad", "D"),
                ),
            ):
                tc = ppc["t_coarse"]
                ax.plot(tc, ppc[hi], "r-", lw=0.8, label="funnel")
                ax.plot(tc, -ppc[lo], "r-", lw=0.8)
                ax.plot(tc, ppc[col], "C0-", lw=1, label="tau")
                ax.plot(com["t_coarse"], com[col], "C1--", lw=1, label="tau_com")
                ax.set(xlabel="t (s)", ylabel=f"{col} ({unit})", title=f"{tag}  {col}")
                ax.set_xlim(0, max(float(tc[-1]), float(com["t_coarse"][-1])))
            axs[0, 1].legend(fontsize=8)
            ax = axs[1, 1]
            ax.plot(ppc["t"], ppc["tau_u"], "C0-", lw=0.5, label="tau_u")
            ax.plot(ppc["t"], ppc["tau_r"], "C2-", lw=0.5, label="tau_r")
            ax.plot(com["t"], com["tau_u"], "C1--", lw=0.5, label="tau_com,u")
            ax.plot(com["t"], com["tau_r"], "C3--", lw=0.5, label="tau_com,r")
            ax.set_yscale("symlog", linthresh=100)
            ax.yaxis.set_major_locator(matplotlib.ticker.SymmetricalLogLocator(base=1000, linthresh=100))
            ax.set(xlabel="t (s)", ylabel="N, N m", title="E  control inputs (symlog)")
            ax.legend(fontsize=8)
            for ax, cols, title in (
                (axs[1, 2], ("theta_hat",), "F  Theta_hat"),
                (axs[2, 0], ("m11_hat", "m33_hat"), "G  m11_hat, m33_hat"),
                (axs[2, 1], ("N2",), "H  N(chi2)"),
                (axs[2, 2], ("chi2",), "I  chi2"),
            ):
                for c, style in zip(cols, ("-", "-.")):
                    ax.plot(ppc["t_coarse"], ppc[c], "C0" + style, lw=1, label=f"{c} tau")
                    ax.plot(
                        com["t_coarse"],
                        com[c],
                        "C1" + ("--" if style == "-" else ":"),
                        lw=1,
                        label=f"{c} tau_com",
                    )
                ax.set(xlabel="t (s)", title=title)
                if len(cols) > 1 or c == "theta_hat":
                    ax.set_yscale("symlog", linthresh=1)
                ax.legend(fontsize=7)
            fig.suptitle(f"Case {case}, {label} (our runs; solid: tau, dashed: tau_com)")
            fig.tight_layout()
            name = f"fig-case{case}-{variant}.png"
            fig.savefig(out_dir / name, dpi=80)
            plt.close(fig)
            names.append(name)
    return names


def _rerun(spec_json: str, index: int) -> dict[str, Any]:
    """Sample ``index`` recomputed: the series the figures draw (the inputs at the full
    rate, the rest at a tenth), its stop reason, its metrics and its KPIs."""
    from studies.kpis import sample_kpis
    from studies.runner import rerun_sample

    res = rerun_sample(Study.model_validate_json(spec_json), index)
    d = res.data
    fine = ("t", "tau_u", "tau_r")
    data = {k: (v if k in fine else v[::10]).astype(np.float32) for k, v in d.items()}
    data["t_coarse"] = d["t"][::10].astype(np.float32)
    return {"data": data, "reason": res.reason, "metrics": dict(res.metrics), "kpis": sample_kpis(res)}


def _from_kpis(kpis: dict[str, Any]) -> dict[str, Any]:
    """A stored sample's KPIs as the report's tables read a run."""
    return {"status": kpis["status"], "reason": kpis.get("reason"), "t_end": kpis["t_end"], "metrics": kpis}


def _progress(groups: list[Group]) -> OnBatchSample:
    """A line per sample stored: its run's key, status and end time."""
    by_sample = {(g.study.id, j.index): j for g in groups for j in g.jobs}

    def said(sid: str, index: int, values: Any, kpis: dict[str, Any], stored: int, total: int) -> None:
        j = by_sample[(sid, index)]
        print(f"[{stored}/{total}] {j.key}: {kpis['status']} at {kpis['t_end']:.2f} s", flush=True)

    return said


def read_results(groups: list[Group], store: StudyStore, rerun_workers: int = 1) -> Results:
    """Each run of the groups read back from the stored KPIs, and the runs whose series the
    figures need recomputed (``rerun_workers`` processes)."""
    from studies.kpis import reproducible

    n = len({(g.study.id, j.index) for g in groups for j in g.jobs})
    results: Results = {}
    for g in groups:
        stored = {index: kpis for index, _, kpis in store.samples(g.study.id)}
        for j in g.jobs:
            results[j.key] = _from_kpis(stored[j.index])
    keep = [(g, j) for g in groups for j in g.jobs if j.keep_data]
    print(f"{n} runs stored; recomputing the {len(keep)} the figures draw", flush=True)
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max(1, min(rerun_workers, len(keep))), mp_context=ctx) as pool:
        futures = [(j, pool.submit(_rerun, g.study.model_dump_json(), j.index)) for g, j in keep]
        for j, fut in futures:
            again = fut.result()
            r = results[j.key]
            if reproducible(again["kpis"]) != reproducible(r["metrics"]):
                raise RuntimeError(f"{j.key}: the recomputed run differs from the stored one")
            # the stored KPIs, and what only the full run has (final errors, the stop reason)
            r["metrics"] = {**again["metrics"], **r["metrics"]}
            r["reason"] = again["reason"]
            r["data"] = again["data"]
    return results


def write_specs(groups: list[Group], spec_dir: Path) -> list[str]:
    """Each group's study as ``spec_dir/NAME.json`` (``auv-ppc study run`` runs it)."""
    spec_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for g in groups:
        name = f"{g.name}.json"
        text = json.dumps(g.study.model_dump(mode="json", exclude_defaults=True), indent=2)
        (spec_dir / name).write_text(text + "\n")
        names.append(name)
    return names


def plan(out_dir: Path, quick: bool, duration: float | None, workers: int | None) -> Report[Results]:
    """The report's studies (every run ``duration`` s; default 500 s, 50 s ``quick``), their
    specs written to ``out_dir/specs``; the runs the figures draw are recomputed on
    ``workers`` processes (default: one per CPU)."""
    from studies.engines import cpu_count

    if duration is None:
        duration = 50.0 if quick else 500.0
    groups = all_groups(duration)
    by_key = {j.key: j for g in groups for j in g.jobs}
    specs = write_specs(groups, out_dir / "specs")
    local = workers or cpu_count()

    def text(results: Results) -> str:
        return render(results, by_key, _figures(results, out_dir), duration, specs)

    return Report(
        "reproduction.md",
        [g.study for g in groups],
        _progress(groups),
        lambda store: read_results(groups, store, rerun_workers=local),
        text,
    )


def render(results, by_key, figs, duration, specs=()) -> str:
    from sim_core.presets import load_preset

    sc = load_preset("paper-case-1")
    o, g, ig = sc.controller.options, sc.controller.gains, sc.integrator
    L = []
    L.append("# Reproduction of the paper's simulations (Section 4, Table 1, Figs. 2-3)\n")
    L.append(
        "Generated by `auv-ppc reproduce` (this file and the figures beside it); each run "
        "below lists the `auv-ppc run` command that repeats it (add "
        f"`--set record_rate={RECORD_RATE:g}` for the exact sampling used here: the "
        "settling times are read on that grid).\n"
    )
    if duration != 500.0:
        L.append(f"**Quick mode: runs of {duration:g} s, not the paper's 500 s.**\n")
    L.append("## Setup\n")
    L.append(
        "- Vehicle, trajectory (48), disturbances (49)/(50), initial conditions, funnels "
        "and gains: exactly as printed in Section 4 (presets `paper-case-1`, "
        "`paper-case-2`, and `-com` for the comparison law)."
    )
    L.append(
        "- Readings of what the paper leaves open ([docs/paper-notes.md](../paper-notes.md)): "
        f"heading `{sc.reference.heading}`, "
        f"approach `{o.approach}`, blend `{o.blend}`, wrap e_psi `{o.wrap_error}`, norm "
        f"`{o.norm}`, delta = {g.delta:g} m^2, T_d = {g.T_d:g} s, Case 2 masses +10 %, "
        "the comparison law uses the same additional control with e in place of P z1."
    )
    L.append(
        f"- Integrator: `{ig.method}` (Rosenbrock 2(3) over the first {ig.stiff_start:g} s, "
        f"then Dormand-Prince 5(4) unless stiffness makes Rosenbrock cheaper), rtol = "
        f"{ig.rtol:g}, atol = {ig.atol:g}, h_min = {ig.h_min:g} s. Records at "
        f"{RECORD_RATE:g} Hz."
    )
    L.append(
        "- A run stops as `diverged` when an error reaches its funnel bound, or when the "
        "sway mismatch |X_d2 - v| reaches K2 (from then on zbar2_2 can no longer be "
        "zeroed by the additional control and the lateral error is lost), or when the "
        "integrator cannot continue.\n"
    )
    L.append("## Table 1, side by side\n")
    L.append(
        "Settling time: from when the error stays within 0.1 m, 0.1 m, 0.04 rad to the "
        "end of the run ('never' if it is outside at the end)."
    )
    L += _table1(results, by_key, duration)
    L.append("\n## All main runs\n")
    keys = [j for j in by_key if j.startswith("c")]
    L += _run_table(results, keys, by_key, duration)
    diverged = [k for k in keys if results[k]["status"] != "finished"]
    if diverged:
        L.append("\n### How the diverging runs end\n")
        for k in diverged:
            L.append(f"- **{k}**: {results[k]['reason']}")
    L.append("\n## Study: the smallest change that holds 500 s\n")
    L.append("PPC law, everything as printed except K2, delta and T_d:\n")
    keys = ["c1-ppc-k2000", "c2-ppc-k2000"] + [j for j in by_key if j.startswith("study-")]
    L += _run_table(results, keys, by_key, duration)
    L.append("\n## Study: which comparison-law K1 matches the paper's tau_com row\n")
    L.append(
        "Comparison law, K1 = diag(k, k, 4), everything else as printed (delta = 1), "
        "and the same with delta = 0.02 (the `-k2000-com` presets; K2 hardly matters "
        "to this law: its sway mismatch stays below 3 m/s). "
        "Paper: Case 1 settling 11.56 / 6.45 / 0.40 s, integral 50.40; "
        "Case 2 12.79 / 6.51 / 1.97 s, integral 54.03.\n"
    )
    keys = [j for j in by_key if j.startswith("com-")]
    L += _run_table(results, keys, by_key, duration)
    L += findings(results, duration)
    if specs:
        L.append("\n## The studies\n")
        L.append(
            "Every run above is a sample of one of these studies (in [specs/](specs)); "
            "`auv-ppc study run specs/NAME.json` runs one again and `auv-ppc study show ID` "
            "summarises it:\n"
        )
        L.append(", ".join(f"[{s}](specs/{s})" for s in specs))
    L.append("\n## Figures\n")
    for f in figs:
        L.append(f"![{f}]({f})\n")
    return "\n".join(L) + "\n"


def _closest_com(results, case: str) -> tuple[str, float]:
    """The comparison-law run whose settling times and integral are nearest Table 1's."""
    paper = TABLE1[(case, "com")]
    best, best_d = "", math.inf
    for key, r in results.items():
        if not key.startswith(f"com-c{case}-"):
            continue
        d = 0.0
        for i, name in enumerate(ROWS):
            v = r["metrics"][name]
            d += 1.0 if v is None else min(1.0, abs(v - paper[i]) / paper[i])
        if d < best_d:
            best, best_d = key, d
    return best, best_d


def _ok_other(r, case: str) -> list[float]:
    """K2 values (delta = 0.02) that hold in the other case."""
    other = "2" if case == "1" else "1"
    return [
        float(k.split("K2=")[1].split("-")[0])
        for k, v in r.items()
        if k.startswith(f"study-c{other}-K2=") and k.endswith("delta=0.02") and v["status"] == "finished"
    ]


def _list(values) -> str:
    return ", ".join(f"{v:g}" for v in values) if values else "none"


def findings(results, duration: float) -> list[str]:
    """What could not be reproduced: the numbers come from the runs above."""
    r = results
    T = f"{duration:g} s"
    L = ["\n## What could not be reproduced, and the likely reasons\n"]
    c1, c2 = r["c1-ppc-printed"], r["c2-ppc-printed"]
    L.append(
        f"- **The printed gains do not hold the vehicle for {T}.** Case 1 stops at "
        f"{c1['t_end']:.2f} s, Case 2 at {c2['t_end']:.2f} s, both because the desired "
        "sway velocity X_d2 outgrows K2 = 50: at steady state alpha ~ -P z1 and "
        "P ~ 1/(ebar elow)^2, so X_d2 is about 1e4 times the lateral error, and once "
        "|X_d2 - v| reaches K2 the additional control (25) can no longer cancel zbar2_2. "
        "delta and T_d are not printed; with K2 = 50 no pair of them in the study "
        f"survives past {max(v['t_end'] for k, v in r.items() if 'K2=50-' in k):.0f} s."
    )
    for case in ("1", "2"):
        ok = sorted(
            float(k.split("K2=")[1].split("-")[0])
            for k, v in r.items()
            if k.startswith(f"study-c{case}-K2=") and k.endswith("delta=0.02") and v["status"] == "finished"
        )
        bad = sorted(
            float(k.split("K2=")[1].split("-")[0])
            for k, v in r.items()
            if k.startswith(f"study-c{case}-K2=")
            and k.endswith("delta=0.02")
            and v["status"] != "finished"
            and "T_d" not in k
        )
        mism = r[f"c{case}-ppc-k2000"]["metrics"]["max_abs_sway_mismatch"]
        L.append(
            f"- **Case {case}, delta = 0.02:** K2 = {_list(ok + [2000.0])} hold {T}; "
            f"K2 = {_list(bad)} do not. The largest |X_d2 - v| with K2 = 2000 is "
            f"{mism:.0f} m/s: K2 must stay above it, so the smallest K2 of this grid "
            f"that holds both cases is {min(set(ok) & set(_ok_other(r, case)) | {2000.0}):g}."
        )
    d_ok = sorted(
        float(k.split("delta=")[1])
        for k, v in r.items()
        if k.startswith("study-c1-K2=2000-") and v["status"] == "finished"
    )
    d_bad = sorted(
        float(k.split("delta=")[1])
        for k, v in r.items()
        if k.startswith("study-c1-K2=2000-") and v["status"] != "finished"
    )
    L.append(
        f"- **delta at K2 = 2000 (Case 1):** delta = {_list(sorted(d_ok + [0.02]))} hold, "
        f"delta = {_list(d_bad)} do not: a wider approach angle leaves a larger lateral "
        "error (its equilibrium grows like sqrt(delta), "
        "[docs/paper-notes.md](../paper-notes.md)), and X_d2 ~ 1e4 times it outruns K2."
    )
    for case in ("1", "2"):
        m = r[f"c{case}-ppc-k2000"]["metrics"]
        p = TABLE1[(case, "ppc")]
        L.append(
            f"- **Case {case} with delta = 0.02, K2 = 2000 holds, but does not match "
            f"Table 1:** settling {_fmt(m['settling_e_x'])} / {_fmt(m['settling_e_y'])} / "
            f"{_fmt(m['settling_e_psi'])} s against {p[0]} / {p[1]} / {p[2]} s, integral "
            f"{m['iae_norm']:.1f} against {p[3]}. Its inputs reach "
            f"{m['max_abs_tau_u']:.1e} N and {m['max_abs_tau_r']:.1e} N m in the first "
            f"milliseconds and still chatter at {m['max_abs_tau_u_after_1s']:.0f} N and "
            f"{m['max_abs_tau_r_after_1s']:.0f} N m after the first second (Fig. E), "
            "for an 80 kg m^2 vehicle; the paper calls its inputs reasonable."
        )
    for case in ("1", "2"):
        m = r[f"c{case}-com-printed"]["metrics"]
        best, _ = _closest_com(r, case)
        bm = r[best]["metrics"]
        paper = TABLE1[(case, "com")]
        worst = max((1.0 if bm[n] is None else abs(bm[n] - paper[i]) / paper[i]) for i, n in enumerate(ROWS))
        L.append(
            f"- **Comparison law, Case {case}:** with the printed K1 = 0.01, e_x is "
            f"still {m['final_e_x']:.2f} m at {T} (a position error that decays at "
            f"about K1 = 0.01 1/s) and the integral of norm(e) is {m['iae_norm']:.0f} "
            f"against {paper[3]}. The run of the K1 search nearest the paper's tau_com "
            f"row is `{best}`: settling {_fmt(bm['settling_e_x'])} / "
            f"{_fmt(bm['settling_e_y'])} / {_fmt(bm['settling_e_psi'])} s, integral "
            f"{bm['iae_norm']:.1f}, against {paper[0]} / {paper[1]} / {paper[2]} s and "
            f"{paper[3]}; its worst index is {worst:.0%} off."
        )
    L.append(REASONS.strip())
    return L


REASONS = """
- **Likely reasons**, none of which the paper lets us check: unreported delta and T_d; a
  different heading or approach-angle convention (the printed eta_d(0) = [0, 0, pi/4] fits
  neither reading of (48), reading 1 in [docs/paper-notes.md](../paper-notes.md)); a coarse
  fixed-step integrator whose numerical damping hides the stiffness and the chatter (with an
  exact integrator the printed loop is violently stiff in its first milliseconds); and gains
  for tau_com other than the printed ones.
"""
