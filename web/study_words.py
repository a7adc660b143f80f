"""What the Studies tab says of its study and its tune as they start, run and end (no viser
imports): the samples stored and the fraction held of those that ran (in words, with its
interval and the refused count: ``server.studies.held_words``, counted by
``studies.kpis.count_outcomes`` as the summary is), a trial's best so far, and how each ended.
"""

from __future__ import annotations

from typing import Any

from server.studies import Final, JobStatus, StudyView, TuneView, held_words
from studies.kpis import HELD, NOT_HELD, REFUSED, count_outcomes


def study_starting(study_id: str, total: int) -> str:
    return f"Study `{study_id}`: starting ({total} samples)."


def study_progress(
    study_id: str | None, stored: int, total: int, samples: dict[int, tuple[dict[str, Any], dict[str, Any]]]
) -> str:
    """Samples stored of the total, and the fraction held so far of those that ran (the
    refused beside it)."""
    n = count_outcomes(kp for _, kp in samples.values())
    words = held_words(n[HELD], n[HELD] + n[NOT_HELD], n[REFUSED])
    return f"Study `{study_id}`: **{stored} of {total}** samples; {words}."


def study_ended(final: Final) -> str:
    """How a study ended (done, cancelled or failed, at how many samples), with its summary."""
    view = final.view
    if not isinstance(view, StudyView):  # its view could not be read
        return f"Study `{final.id}` **failed**: {final.error}"
    text = view.summary.text
    if view.status == JobStatus.FINISHED:
        said = f"**Done** (`{view.id}`, {view.total} samples): {text}."
    else:
        said = f"Study `{view.id}` **{view.status}** at {view.stored} of {view.total}: {text}."
    return said + (f"\n\n{view.error}" if view.error else "")


def tune_starting(tune_id: str, trials: int) -> str:
    return f"Tune `{tune_id}`: starting ({trials} trials)."


def tune_progress(done: int, total: int, best: float | None, why: str | None = None) -> str:
    """Trials done of the total, the best objective so far (None: no feasible trial), and
    why the last trial was infeasible (``why``: None for a feasible one)."""
    text = f"Trial {done} of {total}; best so far " + (
        f"**{best:.4g}**." if best is not None else "none feasible yet."
    )
    return text + (f"  \nTrial {done} infeasible: {why}." if why else "")


def tune_ended(view: TuneView) -> str:
    """How a tune ended: its best trial and gains, or that no trial held every funnel."""
    best = view.best
    if best is not None and best.objective is not None:
        gains = ", ".join(f"{p} = {v:.4g}" for p, v in best.params.items())
        return (
            f"**{view.status.capitalize()}:** best {view.objective} "
            f"{best.objective:.4g} at trial {best.trial}: {gains}."
        )
    whys = [t.why for t in view.trials if t.why]
    common = max(set(whys), key=whys.count) if whys else None
    return f"**{view.status.capitalize()}:** no trial was feasible." + (
        f" The most common reason ({whys.count(common)} of {len(view.trials)} trials): {common}."
        if common
        else ""
    )
