"""The study service's typed boundary: what REST, the websocket and the dashboard all read.

``JobStatus`` is defined here once, and every method of
:class:`server.studies.service.StudyService` returns these models: a study's
:class:`StudyView` (progress, the fraction held with its Wilson interval, KPI quantiles),
a tune's :class:`TuneView` (its trials, the best so far), pages of them, a study's results
table. The stream messages (:mod:`server.studies.streams`) carry the same views. A caller
decides from the fields (``status``, ``stored``, ``total``, ``best``), never from the
sentence in ``summary.text``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, Field

from server.tokens import RUN_TOKEN_HEADER, RUN_TOKEN_PARAM
from studies.kpis import wilson

#: what a job is: a study (samples of a Study) or a tune (trials of a TuneSpec)
JobKind = Literal["study", "tune"]


class JobStatus(StrEnum):
    """A study's or a tune's status (defined once; the UI decides from it)."""

    RUNNING = "running"
    FINISHED = "finished"
    INTERRUPTED = "interrupted"  # the server stopped under it (resumable)
    CANCELLED = "cancelled"  # a client cancelled it (resumable)
    FAILED = "failed"  # an error (``error`` says which)


# --- studies ------------------------------------------------------------------------------


class StudyLinks(BaseModel):
    self: str
    results: str = Field(description="JSON rows; CSV with Accept: text/csv or ?format=csv")
    ws: str = Field(description="websocket path of the progress stream")


class StudySummary(BaseModel):
    """Every stored sample is held, not held (it ran) or refused (not run: its values make no
    valid Scenario); the fraction held is over the samples that ran (studies.kpis.summarise)."""

    samples: int = Field(description="samples stored: run + refused")
    run: int = Field(description="samples that ran: held + not_held")
    refused: int = Field(description="samples refused, not run (their values make no valid Scenario)")
    held: int = Field(description="samples in which every funnel held to the end")
    not_held: int = Field(description="samples that ran and did not hold")
    fraction_held: float | None = Field(description="held / run (None: none ran)")
    fraction_held_ci95: tuple[float, float] = Field(description="Wilson score interval, 95 %, over those run")
    end_causes: dict[str, int] = Field(description="of the samples that ran")
    kpis: dict[str, dict[str, float | int]] = Field(description="per KPI: n, min, mean, q05..q95, max")
    text: str = Field(description="the fraction held and the refused count, in words")


class StudyView(BaseModel):
    id: str
    name: str
    status: JobStatus
    created: str = Field(description="ISO 8601, UTC")
    stored: int = Field(description="samples stored")
    total: int = Field(description="samples in the study")
    axes: list[str] = Field(description="the value columns: the axes, then the drawn seeds")
    code_matches: bool = Field(description="its samples were computed by this server's simulation")
    error: str | None = None
    summary: StudySummary
    links: StudyLinks


class StudyCreated(StudyView):
    control_token: str = Field(
        description=(
            f"the study's control token: send it as {RUN_TOKEN_HEADER} (REST) or "
            f"?{RUN_TOKEN_PARAM}= (websocket) to cancel or resume it; shown only here"
        )
    )
    resumed: bool = Field(description="the study was stored already and continues where it stopped")


class StudiesPage(BaseModel):
    data: list[StudyView]
    count: int


class StudyResults(BaseModel):
    id: str
    columns: list[str] = Field(description="as `auv-ppc study run --out` writes them")
    rows: list[list[Any]]
    count: int = Field(description="rows in the study (stored samples)")
    offset: int


# --- tunes --------------------------------------------------------------------------------


class TrialView(BaseModel):
    trial: int
    params: dict[str, float]
    objective: float | None = Field(description="None: not finite (a scenario gave no value)")
    feasible: bool
    best: float | None = Field(description="the best feasible objective so far, after this trial")
    why: str | None = Field(
        None, description="an infeasible trial: which constraint failed and by how much (None: feasible)"
    )


class TuneLinks(BaseModel):
    self: str
    best: str = Field(description="the best gains as a Scenario (for POST /api/runs)")
    ws: str


class TuneView(BaseModel):
    id: str
    status: JobStatus
    created: str
    objective: str
    trials_done: int
    trials_total: int
    best: TrialView | None = Field(description="the best feasible trial so far")
    trials: list[TrialView] = Field(description="every trial so far, in order: the best-so-far curve")
    error: str | None = None
    links: TuneLinks


class TuneCreated(TuneView):
    control_token: str = Field(description="the tune's control token (cancel); shown only here")


class TunesPage(BaseModel):
    data: list[TuneView]
    count: int


# --- building them ------------------------------------------------------------------------


def study_links(study_id: str) -> StudyLinks:
    return StudyLinks(
        self=f"/api/studies/{study_id}",
        results=f"/api/studies/{study_id}/results",
        ws=f"/ws/studies/{study_id}",
    )


def tune_links(tune_id: str) -> TuneLinks:
    return TuneLinks(
        self=f"/api/tunes/{tune_id}", best=f"/api/tunes/{tune_id}/best", ws=f"/ws/tunes/{tune_id}"
    )


def held_text(held: int, run: int, lo: float, hi: float, refused: int = 0) -> str:
    """The fraction held of the samples that ran, in words, with the refused count beside it:
    "held in 3 of 4 samples run (75 %; 95 % interval 30-95 %); 2 refused (not run)"."""
    if run == 0:
        return f"no sample run; {refused} refused (not run)" if refused else "no samples yet"
    text = (
        f"held in {held} of {run} sample{'s' if run != 1 else ''} run ({100 * held / run:.0f} %; "
        f"95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
    )
    return text + (f"; {refused} refused (not run)" if refused else "")


def held_words(held: int, run: int, refused: int = 0) -> str:
    """:func:`held_text` with its Wilson interval (a dashboard's running count)."""
    lo, hi = wilson(held, run)
    return held_text(held, run, lo, hi, refused)


def study_summary(summ: dict[str, Any]) -> StudySummary:
    """The summary of ``studies.kpis.summarise`` (its record of the stored samples) as a model."""
    lo, hi = summ["fraction_held_ci95"]
    return StudySummary(
        samples=summ["samples"],
        run=summ["run"],
        refused=summ["refused"],
        held=summ["held"],
        not_held=summ["not_held"],
        fraction_held=summ["fraction_held"],
        fraction_held_ci95=(lo, hi),
        end_causes=summ["end_causes"],
        kpis=summ["kpis"],
        text=held_text(summ["held"], summ["run"], lo, hi, summ["refused"]),
    )


def finite(v: float | None) -> float | None:
    """``v``, or None where it is not a finite number (JSON has no inf)."""
    return v if v is not None and math.isfinite(v) else None


def best_trial(trials: Iterable[TrialView]) -> TrialView | None:
    """The feasible trial with the lowest objective (the first of equals), or None."""
    feasible = [t for t in trials if t.feasible and t.objective is not None]
    if not feasible:
        return None
    return min(feasible, key=lambda t: t.objective if t.objective is not None else math.inf)
