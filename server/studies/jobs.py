"""A live study or tune: its thread, its engine, its cancel, and what its thread does.

Threading, as in the run service (:mod:`server.lifecycle`): a :class:`Job`'s watchers, its
trials so far and the service's table of live jobs are read and changed on the event loop
only. Each job has one thread of its own (:func:`run_study_job`, :func:`run_tune_job`) that
runs it and hands everything it has to say to the loop through ``JobContext.post``
(``loop.call_soon_threadsafe``); it writes the job's final status to the store itself. The
one thing another thread does to a job is :meth:`Job.stop_now` (the loop's cancel, or the
service's shutdown): it sets the cancel flag and terminates the job's engine, which is
safe from any thread (:meth:`studies.engines.LocalEngine.terminate`).

Where they run: a study on the engine :func:`studies.engines.engine_for` gives for the
settings (a local pool of ``study_workers`` spawned processes, or the Dask cluster of
``dask_scheduler``), started for it and stopped when it ends; a tune on a local pool of its
own (``studies.tune``), stopped after the trial it is in when cancelled. Both take the local
study workers' turns of their client (:mod:`server.studies.fair`; a study on a Dask cluster
shares the cluster's own).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sqlite3
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from server.studies.fair import BudgetSpent, FairShare
from server.studies.store import ServerStore
from server.studies.streams import STREAM_KPIS, JobSubscription, SampleStored, StreamMessage, TrialDone
from server.studies.views import JobKind, JobStatus, TrialView, best_trial, finite
from studies.engines import OwnedEngine, engine_for
from studies.runner import run_study
from studies.spec import Study
from studies.store import StudyStore
from studies.tune import TuneSpec, tune

log = logging.getLogger("auv_ppc.studies")

#: a stopped job's thread and processes get this long before shutdown goes on without them
STOP_TIMEOUT_S = 30.0


class Cancelled(Exception):
    """Raised inside a job's thread when it is cancelled."""


class Job:
    """A live study or tune: its thread, its cancel flag, its engine, its watchers."""

    def __init__(self, kind: JobKind, job_id: str, client: str | None):
        self.kind: JobKind = kind
        self.id = job_id
        self.client = client
        self.cancel = threading.Event()
        self.stopping = False  # cancelled by the server's shutdown: interrupted, not cancelled
        self.thread: threading.Thread | None = None
        self.engine: OwnedEngine | None = None  # a study's, once made (its thread sets it)
        self.subscribers: set[JobSubscription] = set()  # event loop only
        self.done = asyncio.Event()  # set on the event loop once the thread has ended
        self.trials: list[TrialView] = []  # a tune's trials so far (event loop only)

    def publish(self, msg: StreamMessage) -> None:
        """To every watcher (event loop only); one that fell too far behind is dropped."""
        for sub in list(self.subscribers):
            sub.put(msg)
            if sub.closed:
                self.subscribers.discard(sub)

    def end_streams(self) -> None:
        for sub in list(self.subscribers):
            sub.end()
        self.subscribers.clear()

    def stop_now(self) -> None:
        """Cancel (from any thread): the flag, and the engine's workers terminated at once
        (the samples in flight are lost, those stored are kept)."""
        self.cancel.set()
        engine = self.engine
        if engine is not None:
            engine.terminate()

    def check(self) -> None:
        """In the job's thread: raise Cancelled if it was cancelled."""
        if self.cancel.is_set():
            raise Cancelled()

    def stopped_status(self) -> JobStatus:
        """How a cancelled job ends: interrupted by a shutdown (resumable), else cancelled."""
        return JobStatus.INTERRUPTED if self.stopping else JobStatus.CANCELLED

    def start(self, target: Callable[..., None], *args: Any) -> None:
        self.thread = threading.Thread(
            target=target, args=(self, *args), name=f"auv-ppc-{self.kind}-{self.id}", daemon=True
        )
        self.thread.start()


@dataclass(frozen=True)
class JobContext:
    """What a job's thread needs of the service."""

    study_path: Path  # the study database (the ``studies`` package's tables)
    store: ServerStore  # the server's tables, in the same file
    workers: int  # a study's local workers, a tune's pool
    scheduler: str | None  # a Dask scheduler's address: studies run there
    share: FairShare  # the study workers' turns, client by client (a local engine's)
    #: hand ``fn(*args)`` to the event loop (a no-op once the loop has closed)
    post: Callable[..., None]
    #: on the event loop, once the thread has ended (its final status is stored)
    on_end: Callable[[Job], None]


def run_study_job(job: Job, study: Study, ctx: JobContext) -> None:
    """A study's thread: its engine, ``run_study``, the final status."""
    sid = study.id
    status, error = JobStatus.FAILED, None
    engine: OwnedEngine | None = None
    store: StudyStore | None = None

    def on_sample(index: int, values: dict[str, Any], kpis: dict[str, Any], stored: int, total: int) -> None:
        msg = SampleStored(sid, index, values, {k: kpis.get(k) for k in STREAM_KPIS}, stored, total)
        ctx.post(job.publish, msg)
        job.check()

    try:
        store = StudyStore(ctx.study_path)
        job.check()
        share = ctx.share.gate(job.client)  # local turns, or a cluster's time charged
        engine = engine_for(ctx.workers, ctx.scheduler, gate=share, meter=share)
        job.engine = engine
        job.check()  # cancelled while it connected: stop_now did not see the engine
        engine.start()  # every worker up and its simulation loaded
        job.check()
        run_study(study, store, engine, on_sample=on_sample)
        job.check()
        status = JobStatus.FINISHED if store.count(sid) >= study.n_samples else JobStatus.INTERRUPTED
    except BudgetSpent as exc:  # its client's budget: stopped, resumable when it frees
        status, error = JobStatus.INTERRUPTED, f"stopped: {exc}"
        log.warning("study %s stopped: %s", sid, exc)
    except Exception as exc:
        if job.cancel.is_set():
            status = job.stopped_status()
        else:
            log.exception("study %s failed", sid)
            error = f"{type(exc).__name__}: {exc}"[:2000]
    finally:
        if engine is not None:
            if status is not JobStatus.FINISHED:
                engine.terminate()
            with contextlib.suppress(Exception):
                engine.close()
            engine.reap(STOP_TIMEOUT_S)
        with contextlib.suppress(sqlite3.Error, OSError):
            if store is not None:
                if status is JobStatus.FAILED:
                    store.set_status(sid, "failed")
                elif status is not JobStatus.FINISHED:
                    store.set_status(sid, "interrupted")
                store.close()
            ctx.store.save_status(sid, status, error)
        ctx.post(ctx.on_end, job)


def run_tune_job(job: Job, spec: TuneSpec, ctx: JobContext) -> None:
    """A tune's thread: ``tune`` (it stops after the trial in which it is cancelled, or as it
    waits for a turn), then its trials, best and status stored. Its scenarios take the study
    workers' turns of its client (``ctx.share``) and are charged to its budget, as a study's
    batches are: a spent budget ends it ``interrupted``, saying so."""
    status, error = JobStatus.FAILED, None
    trials: list[TrialView] = []

    def on_trial(
        number: int,
        params: dict[str, float],
        value: float,
        feasible: bool,
        best_so_far: float | None,
        why: str | None,
    ) -> None:
        row = TrialView(
            trial=number,
            params=params,
            objective=finite(value),
            feasible=feasible,
            best=finite(best_so_far),
            why=why,
        )
        trials.append(row)
        ctx.post(_trial_done, job, row)
        job.check()

    try:
        gate = ctx.share.gate(job.client)
        tune(spec, workers=ctx.workers, on_trial=on_trial, isolate=True, gate=gate, stopped=job.cancel.is_set)
        status = JobStatus.FINISHED
    except BudgetSpent as exc:  # its client's budget: stopped, its trials so far kept
        status, error = JobStatus.INTERRUPTED, f"stopped: {exc}"
        log.warning("tune %s stopped: %s", job.id, exc)
    except Exception as exc:
        if job.cancel.is_set():
            status = job.stopped_status()
        else:
            log.exception("tune %s failed", job.id)
            error = f"{type(exc).__name__}: {exc}"[:2000]
    finally:
        with contextlib.suppress(sqlite3.Error, OSError):
            ctx.store.end_tune(job.id, status, trials, best_trial(trials), error)
        ctx.post(ctx.on_end, job)


def _trial_done(job: Job, row: TrialView) -> None:  # on the event loop
    job.trials.append(row)
    job.publish(TrialDone(job.id, row))
