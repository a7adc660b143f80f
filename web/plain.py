"""Demo mode's plain words for the dashboard's technical terms (no viser imports).

Demo mode is for people who do not program: where expert mode says "Sim time", "paper (32)",
"e_x (m) in its funnel" or "settling time of e_x", demo mode says "Time", "the new
controller", "Error in x (m)" or "time to settle in x". The technical term stays within
reach: every place that shows plain words has a collapsed **Details** folder (the run panel,
the Funnels, Signals and Results tabs) whose text names the technical term of each plain one
(``*_details`` here). Expert mode's words are those of ``web.wording`` and
``web.sentences``, unchanged.

Each is a function of values in, text out, tested alone (tests/web/test_plain.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sim_core.presets import changes
from sim_core.scenario import Scenario
from web.wording import LAW_NAMES, METRIC_ROWS, PLAIN_LAW_NAMES, PRESET_LABELS, as_scenario, scenario_label

#: the title of the folder that keeps the technical terms, in every place
DETAILS = "Details"
#: how a Details text starts: the words of expert mode (and of the paper)
IN_EXPERT_WORDS = "In expert mode's words:"

#: the run panel's time box
TIME_LABEL = "Sim time (s)"
PLAIN_TIME_LABEL = "Time (s)"

#: the scenarios as demo mode's dropdown offers them (the demos' names are plain already)
PLAIN_PRESET_LABELS = {
    "demo-sinusoid": PRESET_LABELS["demo-sinusoid"],
    "demo-circle": PRESET_LABELS["demo-circle"],
    "demo-figure-eight": PRESET_LABELS["demo-figure-eight"],
    "paper-case-1": "Paper, case 1, as published",
    "paper-case-2": "Paper, case 2, as published",
    "paper-case-1-k2000": "Paper, case 1, retuned",
    "paper-case-2-k2000": "Paper, case 2, retuned",
}

#: the laws in a table's narrow column
PLAIN_LAW_COLUMNS = {"ppc": "new", "com": "standard"}


def scenario_words(scenario: Scenario | dict[str, Any]) -> str:
    """What a run is, in demo mode's words: its preset's plain label, and "with changed
    settings" when it differs from that preset (``wording.scenario_label`` says how)."""
    sc = as_scenario(scenario)
    if isinstance(sc, str):
        return sc
    label = PLAIN_PRESET_LABELS.get(sc.name, PRESET_LABELS.get(sc.name, sc.name))
    if changes(sc, ignore=frozenset({"controller.law"})):
        label = label.removesuffix(", as published") + ", with changed settings"
    return label


def law_details(laws: Sequence[str] = ("ppc", "com")) -> str:
    """Which law each plain name is: "the new controller is the paper's law, paper (32)"."""
    return "; ".join(f"{PLAIN_LAW_NAMES[law]}: {LAW_NAMES[law]}" for law in laws if law in LAW_NAMES)


def run_details(scenario: Scenario | dict[str, Any] | None, ended: Sequence[str] = (), fix: str = "") -> str:
    """The run panel's Details: the run's scenario as expert mode names it (what changed),
    the time box's and the laws' expert names, how each run ended in expert mode's
    sentences (``ended``) and the gains Try the fix sets (``fix``)."""
    lines = [f"**{IN_EXPERT_WORDS}**"]
    if scenario is not None:
        lines.append(f"Run: {scenario_label(scenario)}.")
    lines.append(f"{PLAIN_TIME_LABEL.removesuffix(' (s)')}: {TIME_LABEL}, the simulated time.")
    lines.append(law_details() + ".")
    lines.append("The bounds: the funnels (prescribed performance).")
    lines += list(ended)
    if fix:
        lines.append(f"Try the fix: {fix}.")
    return "\n\n".join(lines)


# --- the plot panels -------------------------------------------------------------------------

#: the funnel plots' titles (axis -> plain title)
PLAIN_FUNNEL_TITLES = {"x": "Error in x (m)", "y": "Error in y (m)", "psi": "Heading error (rad)"}
PLAIN_ERROR = "error"  # a funnel plot's trace, in its legend

#: the Signals tab's fixed panels: key -> (plain title, plain legend of each trace)
PLAIN_SIGNALS = {
    "tau": ("Push forward (N) and turn (N m)", ("push", "turn")),
    "est": ("What the controller learns of the vehicle", ("uncertainty", "mass (kg)", "turn inertia")),
    "nuss": ("Sideways correction", ("correction", "its input")),
}


def funnels_details() -> str:
    """The Funnels tab's Details: the plots' titles as expert mode writes them."""
    return "\n\n".join(
        [
            f"**{IN_EXPERT_WORDS}**",
            "Error in x (m): e_x (m) in its funnel. Error in y (m): e_y (m) in its funnel. "
            "Heading error (rad): e_psi (rad) in its funnel.",
            "The red dashes: the funnel's upper and lower bounds.",
            law_details() + ".",
        ]
    )


def signals_details() -> str:
    """The Signals tab's Details: its panels' titles and legends as expert mode writes them."""
    return "\n\n".join(
        [
            f"**{IN_EXPERT_WORDS}**",
            "Push forward (N) and turn (N m): tau_u (N), tau_r (N m), the control inputs.",
            "What the controller learns of the vehicle: Theta_hat, m11_hat (kg), m33_hat "
            "(kg m^2), the estimates; uncertainty: Theta_hat (of the virtual parameter), mass: "
            "m11_hat, turn inertia: m33_hat.",
            "Sideways correction: N(chi2) and chi2 (Nussbaum gain), the additional control for "
            "the sideways motion the thrusters cannot push; its input: chi2.",
        ]
    )


# --- the Results tab -------------------------------------------------------------------------

#: the results table's rows in demo mode's words (metric key -> label, unit added as in
#: ``wording.METRIC_ROWS``)
PLAIN_METRICS = {
    "settling_e_x": "time to settle in x",
    "settling_e_y": "time to settle in y",
    "settling_e_psi": "time to settle in heading",
    "iae_norm": "error added up over the run",
    "max_abs_tau_u": "hardest push",
    "max_abs_tau_r": "hardest turn",
    "max_abs_tau_u_after_1s": "hardest push after 1 s",
    "max_abs_tau_r_after_1s": "hardest turn after 1 s",
    "min_funnel_margin": "closest to a bound (0.5 middle, 0 on it)",
    "t_recorded": "length of the run",
}


def results_details(technical_table: str) -> str:
    """The Results tab's Details: each plain row's expert name, and the table in expert
    mode's words (``technical_table``: ``wording.metrics_table``)."""
    rows = "; ".join(f"{PLAIN_METRICS[k]}: {label}" for k, label, _, _ in METRIC_ROWS if k in PLAIN_METRICS)
    cols = "; ".join(f"{PLAIN_LAW_COLUMNS[law]}: {LAW_NAMES[law]}" for law in ("ppc", "com"))
    return "\n\n".join([f"**{IN_EXPERT_WORDS}**", rows + ".", cols + ".", technical_table])
