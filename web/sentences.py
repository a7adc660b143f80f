"""Sentences about a run (no viser imports): where a queued run stands, how a run ended (an
engineer's sentence, and demo mode's plain one for each end cause), and the fix to try after
a run lost to the sway mismatch.

Each is a function of a run's fields in, text out, tested alone (tests/web/test_view.py);
the tab's status line (``web.session``) is made of them.
"""

from __future__ import annotations

import math

from server.model import EndCause, RunStatus
from web.wording import PLAIN_LAW_NAMES

#: the smallest change that holds both paper cases (K2 study, docs/reproduction/)
SWAY_FIX = {"K2": 1200.0, "delta": 0.02}


def suggested_fix(end_cause: EndCause | None) -> dict[str, float] | None:
    """Gains that would hold a run lost to the sway mismatch (|X_d2 - v| reached K2)."""
    return dict(SWAY_FIX) if end_cause is EndCause.SWAY_MISMATCH else None


def fix_sentence(fix: dict[str, float], plain: bool = False) -> str:
    """What the Try-the-fix button (shown just above this sentence) does, and why.

    ``plain``: demo mode's words, without the gains' names (they are under Details) nor
    the reference to the reproduction notes."""
    change = " with ".join(f"{k} = {v:g}" for k, v in fix.items())
    if plain:
        return (
            "**Try the fix** changes the controller's settings by the smallest step that keeps "
            "the vehicle in both of the paper's cases. Then press **Run** again."
        )
    return (
        f"**Try the fix** sets the smallest change that holds both of the paper's cases on "
        f"our grid, {change} (docs/reproduction); then Run again."
    )


def left_funnel(margin: float | None) -> bool:
    """Whether a run's errors reached or left their funnels' bounds at some time: its
    ``min_funnel_margin`` (sim_core.metrics: 0 on a bound, < 0 outside) is not above 0, the
    studies' "not held" (studies.kpis). Only the comparison law (51) can go to its end so: it
    does not use the funnels, and its runs are not stopped at them (the paper's law's are)."""
    return margin is not None and math.isfinite(margin) and margin <= 0


def ordinal(n: int) -> str:
    """1st, 2nd, 3rd, 4th, ..., 11th, 12th, 13th, 21st."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def queue_sentence(position: int, wait_s: float | None) -> str:
    """Where a queued run stands: ``Waiting for the server: 2nd in line, about 10 s.``"""
    if wait_s is None:
        when = "its start depends on runs that are paused or run as fast as possible"
    elif wait_s < 1.0:
        when = "starting in a moment"
    else:
        when = f"about {wait_s:.0f} s" if wait_s < 90 else f"about {wait_s / 60:.0f} min"
    return (
        f"Waiting for the server: **{ordinal(position)} in line**, {when}. The runs already "
        "playing use all the computing time it gives runs; this one starts as soon as one ends."
    )


def status_sentence(
    status: RunStatus | str,
    reason: str | None,
    t: float | None,
    law: str = "ppc",
    margin: float | None = None,
) -> str:
    """What happened to a run, in plain words (``margin``: its ``min_funnel_margin``, which
    says whether a run that went to its end kept its errors in their funnels)."""
    who = "The paper's law" if law == "ppc" else "The comparison law"
    when = f" at t = {t:.2f} s" if t is not None and math.isfinite(t) else ""
    if status == RunStatus.FINISHED:
        if left_funnel(margin):
            return (
                f"{who} ran to the end{when}, but its errors left their funnels (minimum funnel "
                f"margin {margin:.2f}; 0 is on a bound, below 0 outside): it does not use them."
            )
        return f"{who} held all three errors inside their funnels to the end{when}."
    if status == RunStatus.DIVERGED:
        if reason:
            return f"{who} lost the vehicle: {reason.rstrip('.')}."
        return (
            f"{who} lost the vehicle{when}: an error reached its funnel bound, where the "
            "transformed error is infinite and the law has no answer, so the run stopped."
        )
    if status == RunStatus.CANCELLED:
        return f"Stopped{when}."
    if status == RunStatus.FAILED:
        return f"The run failed: {reason or 'its worker stopped'}."
    if status in (RunStatus.RUNNING, RunStatus.QUEUED):
        return f"{who} is running{when}."
    if status == RunStatus.PAUSED:
        return f"Paused{when}."
    return f"{status}{when}" + (f": {reason}" if reason else "")


#: what each end cause means, for someone who does not program ({who}: the controller)
PLAIN_ENDS: dict[EndCause, str] = {
    EndCause.COMPLETED: "{who} kept the vehicle inside every promised bound, all the way to the end.",
    EndCause.FUNNEL_EXIT: "{who} broke its promise{when}: the vehicle left the region it must stay in.",
    # the vehicle hardly slides (Case 1: v of 0.03 m/s at the end); the sideways speed the
    # law asks for (X_d2) runs away from it, and the gap reaches K2 (the sideways gauge)
    EndCause.SWAY_MISMATCH: (
        "{who} lost the vehicle{when}: it asked for a sideways speed the vehicle did not follow, "
        "a gap larger than it can absorb."
    ),
    EndCause.NON_FINITE: "{who} pushed so hard{when} that the numbers blew up, so the run stopped.",
    EndCause.STEP_UNDERFLOW: "The motion became too violent to follow{when}, so the run stopped.",
    EndCause.STEP_BUDGET: "The motion became too violent to follow{when}, so the run stopped.",
    EndCause.CANCELLED: "Stopped{when}.",
    EndCause.PAUSED_TIMEOUT: "Stopped: it was paused for too long.",
    EndCause.WORKER_DIED: "Something went wrong on the server, and the run stopped.",
    EndCause.ERROR: "Something went wrong on the server, and the run stopped.",
    EndCause.CHUNK_BUDGET: (
        "These settings made the simulation too slow to share the server{when}, so the run stopped."
    ),
    EndCause.INTERRUPTED: "The server restarted while this run was going.",
}


#: a run that went to its end with its errors out of their funnels at some time (the
#: comparison law, which does not use them): COMPLETED's sentence would not be true
PLAIN_COMPLETED_OUTSIDE = (
    "{who} made it to the end, but the vehicle did not stay inside the promised bounds: "
    "it was not built to keep them."
)


def plain_end(
    end_cause: EndCause | str | None, t: float | None, law: str = "ppc", margin: float | None = None
) -> str | None:
    """The sentence of ``PLAIN_ENDS`` for an ended run (None for an unknown cause);
    ``margin``: its ``min_funnel_margin`` (a completed run whose errors left their funnels
    gets ``PLAIN_COMPLETED_OUTSIDE``)."""
    try:
        cause = EndCause(end_cause) if end_cause is not None else None
    except ValueError:
        return None
    template = PLAIN_ENDS[cause] if cause is not None else None
    if cause == EndCause.COMPLETED and left_funnel(margin):
        template = PLAIN_COMPLETED_OUTSIDE
    if template is None:
        return None
    who = PLAIN_LAW_NAMES.get(law, "the controller")
    when = f" after {t:.0f} seconds" if t is not None and math.isfinite(t) and t >= 1 else ""
    text = template.format(who=who, when=when)
    return text[0].upper() + text[1:]
