"""The dashboard's names and tables (no viser imports): what scenarios, laws and runs are
called (in an engineer's words and demo mode's), the results table, a run's event log, and
the funnel's half-widths as written beside it.

Each is a function of values in, text out, tested alone (tests/web/test_view.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from server.model import RunView
from sim_core.presets import changes, changes_text
from sim_core.scenario import Scenario

DEFAULT_PRESET = "demo-sinusoid"  # what a new tab opens with (and demo mode shows)

PRINTED_GAINS = " (printed gains)"  # what a paper preset's label says of its gains
#: (label in the dropdown, preset name); the demo first
PRESET_LABELS = {
    "demo-sinusoid": "Demo: sinusoid in a cross current",
    "demo-circle": "Demo: circle",
    "demo-figure-eight": "Demo: figure eight",
    "paper-case-1": f"Paper, Case 1{PRINTED_GAINS}",
    "paper-case-2": f"Paper, Case 2{PRINTED_GAINS}",
    "paper-case-1-k2000": "Paper, Case 1, K2 = 2000, delta = 0.02",
    "paper-case-2-k2000": "Paper, Case 2, K2 = 2000, delta = 0.02",
}


def scenario_label(scenario: Scenario | dict[str, Any]) -> str:
    """What a run is, truthfully: its preset's label, and when it differs from that preset
    (gains, funnel, duration, ...; the law is said apart), what differs:
    "Paper, Case 1, modified: K2 = 1200, delta = 0.02" (a run whose gains differ is not
    named after the printed gains)."""
    if isinstance(scenario, dict):
        raw = scenario
        try:
            scenario = Scenario.from_record(raw)
        except ValueError:
            return str(raw.get("name") or "?")
    label = PRESET_LABELS.get(scenario.name, scenario.name)
    found = changes(scenario, ignore=frozenset({"controller.law"}))
    if not found:
        return label
    if any(path.startswith("controller.gains.") for path, _, _ in found):
        label = label.removesuffix(PRINTED_GAINS)
    return f"{label}, modified: {changes_text(found)}"


#: the results table: (metric key, label, unit, which is better: "lower" | "higher" | None)
METRIC_ROWS = (
    ("settling_e_x", "settling time of e_x", "s", "lower"),
    ("settling_e_y", "settling time of e_y", "s", "lower"),
    ("settling_e_psi", "settling time of e_psi", "s", "lower"),
    ("iae_norm", "integral of ‖e‖", "", "lower"),
    ("max_abs_tau_u", "max |tau_u|", "N", "lower"),
    ("max_abs_tau_r", "max |tau_r|", "N m", "lower"),
    ("max_abs_tau_u_after_1s", "max |tau_u| after 1 s", "N", "lower"),
    ("max_abs_tau_r_after_1s", "max |tau_r| after 1 s", "N m", "lower"),
    ("min_funnel_margin", "min funnel margin (share of its width)", "", "higher"),
    ("t_recorded", "simulated time", "s", None),
)

LAW_NAMES = {"ppc": "paper (32)", "com": "comparison (51)"}
#: the laws as the subject of a sentence (expert mode: "the comparison law (51) runs on")
LAW_SUBJECTS = {"ppc": "the paper's law (32)", "com": "the comparison law (51)"}
#: demo mode names the laws in plain words
PLAIN_LAW_NAMES = {"ppc": "the new controller", "com": "the standard controller"}


def fmt_number(v: object) -> str:
    """Four significant digits, or a dash for a missing value."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.4g}"
    return str(v)


def better_of(values: dict[str, float | None], better: str | None) -> str | None:
    """Which law did better on one metric, or None (a tie, a missing value, no order).

    A missing settling time means the error never settled: the law with a time wins.
    """
    if better is None or len(values) != 2:
        return None
    (la, a), (lb, b) = values.items()
    if a is None or b is None:
        return (la if b is None else lb) if (a is None) != (b is None) and better == "lower" else None
    if a == b or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return la if (a < b) == (better == "lower") else lb


def metrics_table(by_law: dict[str, dict[str, Any]]) -> str:
    """A markdown table: one row per metric, a column per law (``ppc``, ``com``) and, for two
    laws, a column saying which did better."""
    laws = list(by_law)
    if not laws:
        return "_No results yet: press Run._"
    two = len(laws) == 2
    head = (
        "| metric | " + " | ".join(LAW_NAMES.get(law, law) for law in laws) + (" | better |" if two else " |")
    )
    sep = "|---|" + "---:|" * len(laws) + ("---|" if two else "")
    lines = [head, sep]
    for key, label, unit, better in METRIC_ROWS:
        values = {law: (by_law[law] or {}).get(key) for law in laws}
        if all(v is None for v in values.values()) and key.startswith("max_abs"):
            continue
        label = (f"{label} ({unit})" if unit else label).replace("|", "\\|")
        cells = " | ".join(fmt_number(values[law]) for law in laws)
        if two:
            win = better_of(values, better)
            cells += f" | {LAW_NAMES.get(win, win) if win else ''}"
        lines.append(f"| {label} | {cells} |")
    return "\n".join(lines)


def gain_text(name: str, value: Any) -> str:
    """A gain as an event gives it (a number or a vector): ``K2 = 1200``, ``K1 = 0.1, 0.1, 4``."""
    vals = value if isinstance(value, list | tuple) else [value]
    return f"{name} = " + ", ".join(f"{x:.4g}" for x in vals)


#: ``midrun_changes`` names at most this many gain changes, then says how many more
MIDRUN_SHOWN = 2


def midrun_changes(events: Sequence[dict[str, Any]]) -> str:
    """The gains changed while a run ran, from its event log: "K2 = 1200 at 12.3 s" (the
    scenario label says only how the run started), "" when none was."""
    parts = []
    for e in events:
        t = e.get("t")
        if e.get("type") != "set_gains" or not isinstance(t, int | float):
            continue
        parts += [f"{gain_text(k, v)} at {t:.1f} s" for k, v in (e.get("changes") or {}).items()]
    if not parts:
        return ""
    more = len(parts) - MIDRUN_SHOWN
    return "changed mid-run: " + ", ".join(parts[:MIDRUN_SHOWN]) + (f" and {more} more" if more > 0 else "")


def run_label(run: RunView) -> str:
    """One line for a run in the history list: when (UTC), scenario, law, outcome, the gains
    changed mid-run, id."""
    when = run.created.strftime("%m-%d %H:%M:%S")
    law = LAW_NAMES.get(run.law, "?")
    t = run.progress.t
    at = f" at {t:.1f} s" if math.isfinite(t) else ""
    changed = midrun_changes([e.model_dump(mode="json") for e in run.events])
    changed = f" · {changed}" if changed else ""
    return f"{when} · {scenario_label(run.scenario)} · {law} · {run.status}{at}{changed} · {run.id}"


def event_line(event: dict[str, Any]) -> str:
    """One line of a run's event log: ``t = 12.31 s: K2 = 1200, delta = 0.02``."""
    kind = event.get("type")
    t = event.get("t")
    when = f"t = {t:.2f} s" if isinstance(t, int | float) and math.isfinite(t) else "t = ?"
    if kind == "set_gains":
        parts = [gain_text(k, v) for k, v in (event.get("changes") or {}).items()]
        return f"{when}: " + ("; ".join(parts) or "gains unchanged")
    if kind == "speed":
        speed = event.get("speed")
        return f"{when}: speed " + ("as fast as possible" if speed == "max" else f"{speed:g}x")
    return f"{when}: {({'pause': 'paused', 'resume': 'resumed'}).get(str(kind), kind)}"


def event_log(events: list[dict[str, Any]], last: int = 6) -> str:
    """The newest ``last`` events as a markdown list (empty when there are none)."""
    if not events:
        return ""
    lines = [f"- {event_line(e)}" for e in events[-last:]]
    more = len(events) - last
    head = f"**Events** ({more} earlier not shown)" if more > 0 else "**Events**"
    return head + "\n\n" + "\n".join(lines)


def half_width_text(ebar: float, elow: float, unit: str, digits: int = 2) -> str:
    """The funnel's half-widths as written beside it: "±0.80 m" when the two bounds agree
    to the digits shown, else "+0.80 / −0.50 m"."""
    if not (math.isfinite(ebar) and math.isfinite(elow)):
        return f"? {unit}"
    a, b = f"{ebar:.{digits}f}", f"{elow:.{digits}f}"
    return f"±{a} {unit}" if a == b else f"+{a} / −{b} {unit}"
