"""The design study behind the demo presets (docs/demo-presets.md): small grids, printed tables.

Every grid perturbs the final designs of scripts/make_demo_presets.py (imported, so the study
and the presets cannot drift apart) and prints a Markdown table of measured figures. Runs are
sequential, one core, each short. Usage:

    python scripts/demo_study.py final       # the table of the three presets
    python scripts/demo_study.py width       # steady funnel width x T_d: chatter, sway mismatch
    python scripts/demo_study.py width-long  # position funnel width over seeds, 3x duration
    python scripts/demo_study.py delta       # approach-angle width: lateral error vs jitter
    python scripts/demo_study.py start       # the first second: one change at a time
    python scripts/demo_study.py adapt       # Omega, k33, k22 over seeds, 3x duration
    python scripts/demo_study.py paper       # the printed gains on the demo paths (short)
    python scripts/demo_study.py current     # figure-eight: current direction/speed vs seeds
    python scripts/demo_study.py robust      # seeds, 3x duration, masses +-10 %, chunked runs
    python scripts/demo_study.py all

Columns: status (fin = finished, else the time it stopped), margin = min_funnel_margin,
|tau_u|/|tau_r| peaks in the first second (sampled at 20 kHz), after 1 s and after 30 s (on
the preset's 100 Hz grid), jit_u/jit_r = rms of tau minus its 1 s moving average after 30 s
(chatter), "s > 500 N" / "s > 250 N m" = time spent above those limits in the first
second, settling times (Table 1 tolerances), t_0.3 = time from which ||(e_x, e_y)|| stays
<= 0.3 m, e_lat = max ||(e_x, e_y)|| after 40 s, IAE = integral of ||e||, mis = max |X_d2 - v|,
steps, wall_s (integration only) and the real-time factor duration / wall_s.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_demo_presets import DEMOS, scenario  # noqa: E402

from sim_core import Scenario, Simulation, simulate  # noqa: E402
from sim_core.presets import with_overrides  # noqa: E402

NAMES = list(DEMOS)
SHORT = {"demo-sinusoid": "sinusoid", "demo-circle": "circle", "demo-figure-eight": "figure-8"}


# --- measuring ---------------------------------------------------------------------------


def variant(sc: Scenario, **overrides) -> Scenario:
    """A copy with dotted-path overrides (``controller__gains__K2=...`` or a dict key)."""
    return with_overrides(sc, {k.replace("__", "."): v for k, v in overrides.items()})


def first_second(sc: Scenario) -> dict:
    """Peaks of |tau_u|, |tau_r| over [0, 1] s, recorded at 20 kHz (the preset grid is 100 Hz,
    too coarse for a transient that lasts tens of milliseconds). The record rate is set past
    its validated bound on purpose: it only sets the output grid, not the integration."""
    short = sc.model_copy(update={"duration": 1.0, "record_rate": 20_000.0})
    res = simulate(short)
    d = res.data
    out: dict[str, Any] = {"status1": res.status}
    dt = float(d["t"][1] - d["t"][0])
    for c, limit in (("tau_u", 500.0), ("tau_r", 250.0)):
        a = np.abs(d[c])
        i = int(np.nanargmax(a))
        out[f"{c}_1s"] = float(a[i])
        out[f"{c}_1s_at"] = float(d["t"][i])
        out[f"{c}_1s_over"] = float(np.sum(a > limit) * dt)  # s above 500 N / 250 N m
    out["steps_1s"] = res.stats["steps"]
    return out


def _jitter(t, x, ok):
    sel = ok & (t > 30.0)
    x = x[sel]
    k = int(round(1.0 / (t[1] - t[0])))  # 1 s of samples
    if len(x) < 3 * k:
        return math.nan
    ma = np.convolve(x, np.ones(k) / k, mode="same")
    return float(np.sqrt(np.mean((x - ma)[k:-k] ** 2)))


def _stays_below(t, e, thr):
    bad = np.flatnonzero(~(e <= thr))
    if len(bad) == 0:
        return 0.0
    if bad[-1] + 1 >= len(t):
        return None
    return float(t[bad[-1] + 1])


def measure(sc: Scenario, first: bool = False, repeats: int = 1) -> dict:
    """Run ``sc`` (``repeats`` times for the wall time; the median is kept) and collect figures."""
    walls = []
    for _ in range(repeats):
        res = simulate(sc)
        walls.append(res.stats["wall_s"])
    m, d = res.metrics, res.data
    t = d["t"]
    ok = np.isfinite(d["e_x"])
    late = ok & (t > 30.0)
    exy = np.hypot(d["e_x"], d["e_y"])
    after40 = ok & (t > 40.0)
    out = {
        "status": res.status,
        "t_end": res.t_end,
        "reason": res.reason,
        "margin": m["min_funnel_margin"],
        "tau_u_after_1s": m["max_abs_tau_u_after_1s"],
        "tau_r_after_1s": m["max_abs_tau_r_after_1s"],
        "tau_u_after_30s": float(np.nanmax(np.abs(d["tau_u"][late]))) if late.any() else math.nan,
        "tau_r_after_30s": float(np.nanmax(np.abs(d["tau_r"][late]))) if late.any() else math.nan,
        "jit_u": _jitter(t, d["tau_u"], ok),
        "jit_r": _jitter(t, d["tau_r"], ok),
        "settle_x": m["settling_e_x"],
        "settle_y": m["settling_e_y"],
        "settle_psi": m["settling_e_psi"],
        "t_03": _stays_below(t[ok], exy[ok], 0.3) if res.status == "finished" else None,
        "e_lat": float(np.nanmax(exy[after40])) if after40.any() else math.nan,
        "iae": m["iae_norm"],
        "mis": m.get("max_abs_sway_mismatch"),
        "steps": res.stats["steps"],
        "wall_s": statistics.median(walls),
        "theta_end": float(d["theta_hat"][ok][-1]),
        "chi2_min": float(np.nanmin(d["chi2"])),
        "m11_end": float(d["m11_hat"][ok][-1]),
        "m33_end": float(d["m33_hat"][ok][-1]),
    }
    out["rtf"] = res.t_end / out["wall_s"] if out["wall_s"] > 0 else math.inf
    if first:
        out.update(first_second(sc))
    return out


# --- printing ----------------------------------------------------------------------------


def _f(x, p=3):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if not math.isfinite(x):
        return "nan"
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
        return f"{x:.2e}"
    return f"{x:.{p}g}"


def status_cell(r: dict) -> str:
    return "fin" if r["status"] == "finished" else f"stop {r['t_end']:.1f} s"


COLS_RUN = [
    ("status", status_cell),
    ("margin", "margin"),
    ("|tau_u|>1s", "tau_u_after_1s"),
    ("|tau_r|>1s", "tau_r_after_1s"),
    ("|tau_u|>30s", "tau_u_after_30s"),
    ("|tau_r|>30s", "tau_r_after_30s"),
    ("jit_u", "jit_u"),
    ("jit_r", "jit_r"),
    ("e_lat", "e_lat"),
    ("mis", "mis"),
    ("steps", "steps"),
    ("RTF", "rtf"),
]
COLS_FIRST = [
    ("|tau_u| 1st s", "tau_u_1s"),
    ("at", "tau_u_1s_at"),
    ("s > 500 N", "tau_u_1s_over"),
    ("|tau_r| 1st s", "tau_r_1s"),
    ("at", "tau_r_1s_at"),
    ("s > 250 N m", "tau_r_1s_over"),
]


def table(rows: list[tuple[str, dict]], cols, head: str = "case") -> None:
    print("| " + head + " | " + " | ".join(c for c, _ in cols) + " |")
    print("|" + "---|" * (len(cols) + 1))
    for label, r in rows:
        cells = [(k(r) if callable(k) else _f(r.get(k))) for _, k in cols]
        print(f"| {label} | " + " | ".join(cells) + " |", flush=True)
    for label, r in rows:
        if r.get("status", "finished") != "finished" and r.get("reason"):
            print(f"\n- {label}: {r['reason']}")
    print()


def say(text: str) -> None:
    print(text, flush=True)


# --- the grids ---------------------------------------------------------------------------


def seed_sweep(column: str, cases: list[tuple[str, dict]], second: str) -> None:
    """A table with a row per (case, preset) and a cell per seed 1-6 of the circle and
    figure-eight presets run for 3x their duration with the case's overrides: max |tau_r|
    after 30 s / the metric ``second``, or where the run stopped."""
    seeds = range(1, 7)
    print(f"| {column} | preset | " + " | ".join(f"seed {s}" for s in seeds) + " |")
    print("|---|---|" + "---|" * len(seeds))
    for label, overrides in cases:
        for name in ("demo-circle", "demo-figure-eight"):
            sc0 = scenario(name)
            cells = []
            for seed in seeds:
                sc = variant(sc0, duration=3 * sc0.duration, **{"disturbance.seed": seed, **overrides})
                r = measure(sc)
                cells.append(
                    f"{_f(r['tau_r_after_30s'])} / {_f(r[second], 2)}"
                    if r["status"] == "finished"
                    else f"stop {r['t_end']:.0f} s"
                )
            print(f"| {label} | {SHORT[name]} | " + " | ".join(cells) + " |", flush=True)
    print()


def grid_final() -> None:
    say("## The three presets (wall_s: median of 3 runs)\n")
    rows = []
    for name in NAMES:
        rows.append((SHORT[name], measure(scenario(name), first=True, repeats=3)))
    cols = (
        [("status", status_cell), ("duration s", lambda r: _f(r["t_end"])), ("margin", "margin")]
        + COLS_FIRST
        + [
            ("|tau_u|>1s", "tau_u_after_1s"),
            ("|tau_r|>1s", "tau_r_after_1s"),
            ("|tau_u|>30s", "tau_u_after_30s"),
            ("|tau_r|>30s", "tau_r_after_30s"),
            ("jit_u", "jit_u"),
            ("jit_r", "jit_r"),
            ("settle e_x", "settle_x"),
            ("settle e_y", "settle_y"),
            ("settle e_psi", "settle_psi"),
            ("t_0.3", "t_03"),
            ("e_lat", "e_lat"),
            ("IAE", "iae"),
            ("mis", "mis"),
            ("steps", "steps"),
            ("wall_s", "wall_s"),
            ("RTF", "rtf"),
        ]
    )
    table(rows, cols, "preset")
    say(
        "Adaptive states at the end: "
        + "; ".join(
            f"{lab}: Theta_hat {_f(r['theta_end'])}, m11_hat {_f(r['m11_end'])}, m33_hat "
            f"{_f(r['m33_end'])}, min chi2 {_f(r['chi2_min'])}"
            for lab, r in rows
        )
        + "\n"
    )
    say("Recorded at 1 kHz instead of 100 Hz (same integration, finer output grid):\n")
    rows = [(SHORT[n], measure(variant(scenario(n), record_rate=1000.0))) for n in NAMES]
    table(
        rows,
        [
            ("|tau_u|>1s", "tau_u_after_1s"),
            ("|tau_r|>1s", "tau_r_after_1s"),
            ("jit_u", "jit_u"),
            ("jit_r", "jit_r"),
            ("margin", "margin"),
            ("IAE", "iae"),
        ],
        "preset",
    )


def grid_width() -> None:
    say("## Steady funnel width and T_d (circle, 120 s; other values as the preset)\n")
    say(
        "Outer gain at e = 0: g = K1 + 1/(ebar_inf elow_inf)^2; the product g T_d is shown "
        "for the yaw axis.\n"
    )
    base = variant(scenario("demo-circle"), duration=120.0)
    rows = []
    for td in (0.05, 0.01):
        for pinf in (0.3, 0.5, 0.8):
            for psinf in (0.1, 0.2, 0.35, 0.5):
                sc = variant(
                    base,
                    **{
                        "controller.gains.T_d": td,
                        "funnel.x.ebar_inf": pinf,
                        "funnel.x.elow_inf": pinf,
                        "funnel.y.ebar_inf": pinf,
                        "funnel.y.elow_inf": pinf,
                        "funnel.psi.ebar_inf": psinf,
                        "funnel.psi.elow_inf": psinf,
                    },
                )
                g = 0.15 + 1.0 / psinf**4
                rows.append((f"T_d {td}, pos {pinf}, psi {psinf} (g T_d {g * td:.2g})", measure(sc)))
    table(rows, COLS_RUN)


def grid_width_long() -> None:
    say("## Steady position-funnel width over seeds 1-6 and 3x the duration (T_d 0.01, psi 0.35)\n")
    say("Cell: max |tau_r| after 30 s (N m) / max |X_d2 - v| (m/s), or where the run stopped.\n")
    seed_sweep(
        "position ebar_inf = elow_inf",
        [
            (
                f"{pinf} m",
                {
                    "funnel.x.ebar_inf": pinf,
                    "funnel.x.elow_inf": pinf,
                    "funnel.y.ebar_inf": pinf,
                    "funnel.y.elow_inf": pinf,
                },
            )
            for pinf in (0.5, 0.6, 0.8)
        ],
        "mis",
    )


def grid_delta() -> None:
    say("## Approach-angle width delta (full presets)\n")
    say(
        "Predicted lateral equilibrium sqrt(delta atanh(2 beta / pi)) with crab angle beta = "
        "asin(0.2/0.5) = 0.41 rad: 0.09, 0.12, 0.16, 0.23, 0.37 m for delta 0.03 .. 0.5.\n"
    )
    rows = []
    for name in NAMES:
        for delta in (0.03, 0.05, 0.1, 0.2, 0.5):
            sc = variant(scenario(name), **{"controller.gains.delta": delta})
            rows.append((f"{SHORT[name]}, delta {delta}", measure(sc)))
    table(rows, COLS_RUN + [("settle e_y", "settle_y"), ("t_0.3", "t_03"), ("IAE", "iae")])
    say("### Small delta over seeds 1-6 and 3x the duration\n")
    say("Cell: max |tau_r| after 30 s (N m) / max ||(e_x, e_y)|| after 40 s (m), or where the run stopped.\n")
    seed_sweep(
        "delta", [(f"{delta}", {"controller.gains.delta": delta}) for delta in (0.02, 0.03, 0.05)], "e_lat"
    )


def grid_start() -> None:
    say("## The first second: one change at a time from the preset (60 s runs)\n")
    changes: list[tuple[str, dict[str, Any]]] = [
        ("preset", {}),
        ("nu(0) = 0 (paper)", {"initial.nu": [0.0, 0.0, 0.0]}),
        ("K3 paper (50,40,50,40,30)", {"controller.gains.K3": [50, 40, 50, 40, 30]}),
        ("k12 = k23 = 2", {"controller.gains.K3": [5, 2, 50, 2, 30]}),
        ("k11 = 10", {"controller.gains.K3": [10, 1, 50, 1, 30]}),
        ("k33 = 20", {"controller.gains.K3": [5, 1, 50, 1, 20]}),
        ("K1 paper (0.01,0.01,4)", {"controller.gains.K1": [0.01, 0.01, 4.0]}),
        ("K1_3 = 0.3", {"controller.gains.K1": [0.1, 0.1, 0.3]}),
        ("K1_xy = 0.05", {"controller.gains.K1": [0.05, 0.05, 0.15]}),
        ("mu_psi = 0.1", {"funnel.psi.mu": 0.1}),
        ("mu_xy = 0.05", {"funnel.x.mu": 0.05, "funnel.y.mu": 0.05}),
        ("H = Gamma = 200 (paper)", {"controller.gains.H": [200, 200, 200], "controller.gains.Gamma": 200.0}),
        ("H = 50, Gamma = 5", {"controller.gains.H": [50, 50, 50], "controller.gains.Gamma": 5.0}),
        ("Omega = 0.01 (paper)", {"controller.gains.Omega": [0.01, 0.01, 0.01]}),
        ("T_d = 0.05 (NOTES)", {"controller.gains.T_d": 0.05}),
    ]
    cols = COLS_FIRST + [
        ("steps 1st s", "steps_1s"),
        ("|tau_u|>1s", "tau_u_after_1s"),
        ("|tau_r|>1s", "tau_r_after_1s"),
        ("t_0.3", "t_03"),
        ("settle e_psi", "settle_psi"),
        ("margin", "margin"),
    ]
    for name in NAMES:
        rows = []
        for label, ch in changes:
            sc = variant(scenario(name), duration=60.0, **ch)
            rows.append((label, measure(sc, first=True)))
        if name == "demo-figure-eight":
            sc = variant(scenario(name), duration=60.0, **{"initial.nu": [0.5, 0.0, 0.0]})
            rows.append(("nu(0) = (0.5, 0, 0) instead of path speed 0.88", measure(sc, first=True)))
        # the paper's yaw funnel start (1.0, 0.5), mirrored for a negative e_psi(0)
        start = (0.5, 1.0) if name == "demo-circle" else (1.0, 0.5)
        sc = variant(
            scenario(name), duration=60.0, **{"funnel.psi.ebar0": start[0], "funnel.psi.elow0": start[1]}
        )
        rows.append((f"yaw funnel start ({start[0]}, {start[1]}) (paper's widths)", measure(sc, first=True)))
        say(f"### {SHORT[name]}\n")
        table(rows, cols, "change")


def grid_adapt() -> None:
    say("## Leak Omega, yaw gain k33 and sway gain k22 over seeds 1-4 and 3x the duration\n")
    say(
        "Cell: worst max |tau_r| after 30 s over the four seeds (N m) / worst jitter of tau_r; "
        "or how many runs stopped.\n"
    )
    print("| Omega | k33 | k22 | circle | figure-eight |")
    print("|---|---|---|---|---|")
    for omega in (0.001, 0.01):
        for k33 in (20.0, 30.0):
            for k22 in (5.0, 50.0):
                cells = []
                for name in ("demo-circle", "demo-figure-eight"):
                    sc0 = scenario(name)
                    worst, jit, stops = 0.0, 0.0, 0
                    for seed in range(1, 5):
                        sc = variant(
                            sc0,
                            duration=3 * sc0.duration,
                            **{
                                "disturbance.seed": seed,
                                "controller.gains.Omega": [omega] * 3,
                                "controller.gains.K3": [5.0, 1.0, k22, 1.0, k33],
                            },
                        )
                        r = measure(sc)
                        if r["status"] != "finished":
                            stops += 1
                            continue
                        worst = max(worst, r["tau_r_after_30s"])
                        jit = max(jit, r["jit_r"])
                    cells.append(f"{_f(worst)} / {_f(jit)}" + (f" ({stops} stopped)" if stops else ""))
                print(f"| {omega} | {k33:g} | {k22:g} | " + " | ".join(cells) + " |", flush=True)
    print()


def grid_paper() -> None:
    say(
        "## The paper's printed gains on the demo paths (60 s). 'Printed gains' = every value "
        "of Section 4.1 with the NOTES defaults delta = 1 m^2, T_d = 0.05 s\n"
    )
    printed = {"controller.gains": Scenario().controller.gains.model_dump()}
    paper_funnel = {"funnel": Scenario().funnel.model_dump()}
    rows = []
    for name in ("demo-sinusoid", "demo-circle"):
        base = variant(scenario(name), duration=60.0, **printed)
        rows.append((f"{SHORT[name]}: printed gains, demo funnel and start", measure(base, first=True)))
        if name == "demo-sinusoid":
            sc = variant(base, **paper_funnel, **{"initial.nu": [0.0, 0.0, 0.0]})
            rows.append((f"{SHORT[name]}: printed gains and funnel, nu(0) = 0", measure(sc, first=True)))
            sc = variant(
                base,
                **paper_funnel,
                **{
                    "initial.nu": [0.0, 0.0, 0.0],
                    "controller.gains.K2": 2000.0,
                    "controller.gains.delta": 0.02,
                },
            )
            rows.append((f"{SHORT[name]}: same, K2 = 2000, delta = 0.02 (NOTES)", measure(sc, first=True)))
    table(rows, COLS_FIRST + [("steps 1st s", "steps_1s")] + COLS_RUN)


def grid_current() -> None:
    say("## Figure-eight: current speed and direction over seeds 1-6 (800 s = 3.2 laps)\n")
    say("Cell: fin (max |tau_r| after 30 s) or the time the run stopped.\n")
    base = variant(scenario("demo-figure-eight"), duration=800.0)
    print("| mean speed, direction | " + " | ".join(f"seed {s}" for s in range(1, 7)) + " |")
    print("|---|" + "---|" * 6)
    for speed in (0.1, 0.15, 0.2):
        for direction, dlab in ((0.0, "0"), (math.pi / 4, "pi/4"), (math.pi / 2, "pi/2")):
            cells = []
            for seed in range(1, 7):
                sc = variant(
                    base,
                    **{
                        "disturbance.mean_speed": speed,
                        "disturbance.mean_direction": direction,
                        "disturbance.seed": seed,
                    },
                )
                r = measure(sc)
                cells.append(
                    f"fin ({_f(r['tau_r_after_30s'])})"
                    if r["status"] == "finished"
                    else f"stop {r['t_end']:.0f} s"
                )
            print(f"| {speed} m/s, {dlab} | " + " | ".join(cells) + " |", flush=True)
    for direction, dlab in ((0.0, "0"), (math.pi / 4, "pi/4")):
        cells = []
        for seed in range(1, 7):
            sc = variant(
                base,
                **{
                    "disturbance.mean_speed": 0.2,
                    "disturbance.mean_direction": direction,
                    "disturbance.seed": seed,
                    "controller.gains.delta": 0.1,
                },
            )
            r = measure(sc)
            cells.append(
                f"fin ({_f(r['tau_r_after_30s'])})"
                if r["status"] == "finished"
                else f"stop {r['t_end']:.0f} s"
            )
        print(f"| 0.2 m/s, {dlab}, delta = 0.1 | " + " | ".join(cells) + " |", flush=True)
    print()
    say("### The turn-around: current 0.2 m/s toward 0, delta = 0.1, seed 1\n")
    sc = variant(
        base,
        **{
            "disturbance.mean_speed": 0.2,
            "disturbance.mean_direction": 0.0,
            "disturbance.seed": 1,
            "controller.gains.delta": 0.1,
        },
    )
    res = simulate(sc)
    say(f"Stopped: {res.reason}\n")
    d = res.data
    ok = np.flatnonzero(np.isfinite(d["e_x"]))
    t_last = float(d["t"][ok[-1]])
    print(
        "| t (s) | along-track error (m) | lateral error (m) | psi_d (rad) | psi_alpha (rad) | e_psi (rad) |"
    )
    print("|---|---|---|---|---|---|")
    for tt in np.arange(math.floor(t_last) - 4.0, t_last, 0.5):
        i = int(np.searchsorted(d["t"], tt))
        pd = d["psi_d"][i]
        along = d["e_x"][i] * math.cos(pd) + d["e_y"][i] * math.sin(pd)
        lat = -d["e_x"][i] * math.sin(pd) + d["e_y"][i] * math.cos(pd)
        print(
            f"| {d['t'][i]:.2f} | {along:+.3f} | {lat:+.3f} | {pd:+.3f} | "
            f"{d['psi_alpha'][i]:+.3f} | {d['e_psi'][i]:+.4f} |"
        )
    print()


def grid_robust() -> None:
    say("## Robustness of the presets\n")
    rows = []
    for name in NAMES:
        sc0 = scenario(name)
        if sc0.disturbance.kind == "gauss-markov":
            for seed in range(1, 9):
                rows.append(
                    (f"{SHORT[name]}, seed {seed}", measure(variant(sc0, **{"disturbance.seed": seed})))
                )
        rows.append((f"{SHORT[name]}, 3x duration", measure(variant(sc0, duration=3 * sc0.duration))))
        rows.append((f"{SHORT[name]}, 10x duration", measure(variant(sc0, duration=10 * sc0.duration))))
        for s in (0.9, 1.1):
            rows.append(
                (f"{SHORT[name]}, masses x{s}", measure(variant(sc0, **{"vehicle.mass_scale": [s, s, s]})))
            )
    table(
        rows,
        COLS_RUN
        + [
            ("settle e_psi", "settle_psi"),
            ("t_0.3", "t_03"),
            ("IAE", "iae"),
            ("Theta_hat end", "theta_end"),
            ("min chi2", "chi2_min"),
        ],
    )
    say("Chunked (1 s chunks, as the dashboard runs it) against one call:\n")
    print("| preset | IAE one call | IAE chunked | max abs diff e_x, e_y, e_psi over the run |")
    print("|---|---|---|---|")
    for name in NAMES:
        sc = scenario(name)
        one = simulate(sc)
        sim = Simulation(sc)
        for _ in sim.chunks(1.0):
            pass
        ch = sim.result()
        diff = max(float(np.nanmax(np.abs(one.data[c] - ch.data[c]))) for c in ("e_x", "e_y", "e_psi"))
        print(
            f"| {SHORT[name]} | {_f(one.metrics['iae_norm'], 6)} | "
            f"{_f(ch.metrics['iae_norm'], 6)} | {_f(diff)} |",
            flush=True,
        )
    print()


GRIDS = {
    "final": grid_final,
    "width": grid_width,
    "width-long": grid_width_long,
    "delta": grid_delta,
    "start": grid_start,
    "adapt": grid_adapt,
    "paper": grid_paper,
    "current": grid_current,
    "robust": grid_robust,
}


def main(argv: list[str]) -> int:
    which = argv[1:] or ["final"]
    if which == ["all"]:
        which = list(GRIDS)
    unknown = [w for w in which if w not in GRIDS]
    if unknown:
        print(f"unknown grid(s) {unknown}; choose from {', '.join(GRIDS)} or all", file=sys.stderr)
        return 2
    simulate(Scenario(duration=0.01))  # compile (or load the numba cache) outside the timings
    for w in which:
        t0 = time.perf_counter()
        GRIDS[w]()
        say(f"_(grid `{w}`: {time.perf_counter() - t0:.0f} s)_\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
