"""What the dashboard says of sharing: the Share button's links, a link it could not open,
a link it opened, and the History tab's button to a run's one-page summary."""

from __future__ import annotations

import html

from sim_core.presets import changes, changes_text
from sim_core.scenario import Scenario
from web import wording

SHARE_TITLE = "Share: links that open this dashboard"
TOKEN_NOTE = (
    "This server needs its token: the link opens for whoever has it (it does not carry it, "
    "nor any run's control token); anyone else is told to ask for it."
)


def share_text(
    run_link: str | None,
    run_at: tuple[str, float] | None,
    what_if: str | None,
    what_if_refused: str | None,
    token_required: bool,
) -> str:
    """The Share button's answer: the link to the tab's run at its moment (``run_at``: its
    id and time), the link to the what-if in the inputs (or why there is none)."""
    parts = []
    if run_link is not None and run_at is not None:
        run_id, t = run_at
        parts.append(f"**This run at t = {t:.2f} s** (`{run_id}`, opened at that moment):\n\n`{run_link}`")
    if what_if is not None:
        parts.append(f"**This what-if**, filled in and ready to Run:\n\n`{what_if}`")
    elif what_if_refused is not None:
        parts.append(f"No what-if link: the inputs would be refused ({what_if_refused}).")
    if token_required:
        parts.append(TOKEN_NOTE)
    return "\n\n".join(parts)


def link_refused(field: str, why: str) -> str:
    """A link the tab could not open: the field named, nothing started."""
    why = why if why.startswith(field) else f"{field}: {why}"
    return f"**This link cannot be opened:** {why}. Nothing was started or changed."


def what_if_opened(sc: Scenario, compare: bool, left_demo: bool = False) -> str:
    """A what-if opened from a link; ``left_demo``: the tab left demo mode to show its inputs."""
    found = changes(sc, ignore=frozenset({"controller.law"}))
    label = wording.PRESET_LABELS.get(sc.name, sc.name)
    what = f"changed: {changes_text(found)}" if found else "as it ships"
    pair = " Both laws will run side by side." if compare else ""
    shown = " (demo mode is off, to show them)" if left_demo else ""
    return f"**Opened from a link:** {label}, {what}. The inputs are filled in{shown}.{pair} Press **Run**."


def run_opened(run_id: str, t: float, t_end: float) -> str:
    """A run opened from a link, shown at ``t`` s of its ``t_end``."""
    on = " **Play replay** (History) plays it on from there." if t < t_end else ""
    return f"**Opened from a link:** run `{run_id}` at t = {t:.2f} s of {t_end:.2f} s.{on}"


def summary_button(run_id: str) -> str:
    """The History tab's button to a run's one-page summary (a new browser tab)."""
    href = html.escape(f"/api/runs/{run_id}/report.html", quote=True)
    return (
        f'<a href="{href}" target="_blank" rel="noopener" class="auv-summary" '
        # border-box: the padding inside the panel's width (it ran past the panel's edge)
        'style="display:block;box-sizing:border-box;max-width:100%;white-space:normal;'
        "text-align:center;padding:0.45em 0.6em;border-radius:4px;"
        'background:#228be6;color:white;text-decoration:none;font-weight:600;margin:0.3em 0">'
        f"Open the one-page summary of run {html.escape(run_id)}</a>"
    )
