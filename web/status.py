"""The status line: what a tab says of its runs, composed from their tracks.

Each function returns the words for one moment of the tab's runs (started, sped up, one law
of a pair ended, all ended, a replay opened); the session puts them in the panel. The
sentences of one run are ``web.sentences``'s, in expert mode's words or demo mode's plain
ones; this module composes them, with the runs' label, into what the panel says.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from server.model import RunStatus, RunView
from web import plain
from web.live import Track
from web.panels import PlotTabs, RunPanel
from web.plain import PLAIN_LAW_COLUMNS, PLAIN_METRICS
from web.sentences import fix_sentence, plain_end, queue_sentence, status_sentence, suggested_fix
from web.wording import LAW_NAMES, LAW_SUBJECTS, PLAIN_LAW_NAMES, metrics_table, midrun_changes


def running(label: str, pair: bool = False, plain: bool = False) -> str:
    """A run of the tab plays (``pair``: beside the comparison law; ``plain``: demo mode's
    words, the standard controller)."""
    beside = " beside the standard controller." if plain else " beside the comparison law."
    return f"Running **{label}**" + (beside if pair else ".")


def starting(label: str) -> str:
    """Run was clicked and the server has not answered yet."""
    return f"Starting **{label}**…"


def paused(label: str) -> str:
    """The tab's runs are paused (at the next step boundary: the Sim time box says when)."""
    return f"Paused **{label}**."


class QueueWatch:
    """The status line of the tab's queued run: where it stands while it waits, and that it
    runs once it starts."""

    def __init__(self) -> None:
        self.waiting = False  # the status line says where a queued run of the tab stands

    def created(self, run: RunView) -> str | None:
        """The status line for the tab's run as the server created it: where it stands if
        it was queued (None if it runs)."""
        self.waiting = run.status == RunStatus.QUEUED
        if not self.waiting:
            return None
        q = run.queue
        return queue_sentence(q.position, q.wait_s) if q is not None else queue_sentence(1, None)

    def heard(self, track: Track, first: Track | None, label: str) -> str | None:
        """A status message of ``track`` (``first``: the tab's first run): what the status
        line says now, or None."""
        if not track.owned or track is not first:
            return None
        if track.queue is not None:
            self.waiting = True
            return queue_sentence(*track.queue)
        if self.waiting and track.status == RunStatus.RUNNING:
            self.waiting = False
            return running(label)
        return None


def paced_up(label: str, speed: str, plain: bool = False) -> str:
    """Demo mode's run is past its slow start (``web.pacing``); ``plain``: in demo mode's
    words (the funnels are the bounds there)."""
    closed = "the bounds have closed in" if plain else "the funnels have closed in"
    return f"Running **{label}**: {closed}, now at {speed}."


def technical_end(t: Track) -> str:
    """What happened to a track's run, in expert mode's words (``status_sentence``)."""
    return status_sentence(t.status, t.reason, t.t, t.law, t.margin)


def plain_end_of(t: Track) -> str | None:
    """The same in demo mode's plain words (``plain_end``; None for an unknown cause)."""
    return plain_end(t.end_cause, t.t, t.law, t.margin)


def one_ended(tracks: Sequence[Track], label: str, plain: bool) -> str | None:
    """One law of a pair has ended while the other runs on: which, why and when, in demo
    mode's plain words (``plain``) or the technical ones; None unless that is so."""
    ended = [t for t in tracks if t.final]
    going = [t for t in tracks if not t.final]
    if not ended or not going:
        return None
    words = [(plain_end_of(t) if plain else None) or technical_end(t) for t in ended]
    names = PLAIN_LAW_NAMES if plain else LAW_SUBJECTS
    on = " and ".join(names.get(t.law, t.law) for t in going)
    return f"Running **{label}**. " + " ".join(words) + f" {on[:1].upper()}{on[1:]} runs on."


@dataclass(frozen=True)
class Ending:
    """What the panel says once every run of the tab has ended."""

    line: str  # the status line
    words: list[str]  # what it says of each run (in the tracks' order)
    details: str  # demo mode: the technical sentences, folded under Details ("" otherwise)
    folded: bool  # whether the technical sentences are folded under Details
    fix: dict[str, float] | None  # the gains to try (a run lost to the sway mismatch)
    fix_text: str  # what the Try-the-fix button does ("" without a fix)


def ending(tracks: Sequence[Track], label: str, demo: bool) -> Ending:
    """The runs' ends: demo mode puts the plain sentence in the panel and the technical one
    under Details; a fix suggested for a run of the tab's own is offered."""
    technical = [technical_end(t) for t in tracks]
    plain = [plain_end_of(t) for t in tracks] if demo else []
    words = [p or w for p, w in zip(plain, technical)] if plain else list(technical)
    fixes = [suggested_fix(t.end_cause) for t in tracks if t.owned]
    fix = next((f for f in fixes if f), None)
    return Ending(
        line="\n\n".join([f"**{label}**", *words] if label else words),
        words=words,
        details="\n\n".join(technical) if plain else "",
        folded=bool(plain),
        fix=fix,
        fix_text=fix_sentence(fix, plain=bool(plain)) if fix else "",
    )


def show_ending(ui: RunPanel, end: Ending) -> None:
    """The Details fold and Try the fix as ``end`` says (the status line is the caller's)."""
    # demo mode: the plain sentence in the panel, the technical one folded under Details
    ui.details_md.content = end.details
    ui.details_folder.visible = end.folded
    # the button right under the sentence saying what went wrong, what it does under it:
    # both in view at 1280x800 in demo mode's large type
    ui.fix_md.content = end.fix_text
    ui.fix_btn.visible = end.fix is not None


def clear(ui: RunPanel, tabs: PlotTabs) -> None:
    """Nothing said of runs: no Details or Try the fix, no event log, no results."""
    ui.fix_btn.visible = False
    ui.fix_md.content = ""
    ui.details_folder.visible = False
    ui.events_md.content = ""
    tabs.metrics_md.content = metrics_table({})
    tabs.details_md[-1].content = plain.results_details(metrics_table({}))
    tabs.links_md.content = ""


def replay_opened(tracks: Sequence[Track], label: str, plain: bool = False) -> str:
    """A stored run (or its pair) opened as a replay: which, and how each ended (``plain``:
    in demo mode's words)."""
    words = [(plain_end_of(t) if plain else None) or technical_end(t) for t in tracks]
    return (
        "Replay of run " + ", ".join(f"`{t.run_id}`" for t in tracks) + f" ({label}): "
        "drag the timeline.\n\n" + "\n\n".join(words)
    )


def results(tracks: Sequence[Track], label: str, plain: bool = False) -> tuple[str, str]:
    """The Results tab: the metrics table (under the runs' label) and the download links;
    ``plain``: in demo mode's words (``web.plain``: the table in expert mode's words is the
    Results tab's Details)."""
    by_law = {t.law: t.metrics or {} for t in tracks}
    names = PLAIN_LAW_NAMES if plain else LAW_NAMES
    if plain:
        table = metrics_table(by_law, PLAIN_METRICS, PLAIN_LAW_COLUMNS)
    else:
        table = metrics_table(by_law)
    links = "  \n".join(
        f"{names.get(t.law, t.law)}, run `{t.run_id}`: "
        f"[CSV]({t.links.data_csv}) · [JSON]({t.links.data_json})"
        for t in tracks
    )
    changed = [
        f"{names.get(t.law, t.law)}: " + ("settings changed during the run" if plain else c)
        for t in tracks
        if (c := midrun_changes(t.events))
    ]
    head = "  \n".join([f"**{label}**"] * bool(label) + changed)
    return (f"{head}\n\n{table}" if head else table), links


def results_details(tracks: Sequence[Track]) -> str:
    """The Results tab's Details in demo mode: the plain rows' expert names, the table in
    expert mode's words (``web.plain.results_details``)."""
    return plain.results_details(metrics_table({t.law: t.metrics or {} for t in tracks}))


def gains_text(changes: dict[str, float]) -> str:
    """Gains as the event log writes them: "K2 = 1200, delta = 0.02"."""
    return ", ".join(f"{k} = {v:g}" for k, v in changes.items())


def gains_set(changes: dict[str, float], plain: bool = False) -> str:
    """The gains Try the fix set (``plain``: demo mode's words; the gains are under Details)."""
    if plain:
        return "The fix is set: the controller's settings have changed. Press **Run**."
    return f"Gains set: {gains_text(changes)}. Press **Run**."
