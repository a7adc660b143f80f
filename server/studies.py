"""The study service: studies and tunes run in background threads, on engines of their own.

``StudyService`` is the one object the REST routes (:mod:`server.api.studies`) and the
dashboard's Studies tab call; it returns models, never dicts. It sits on the ``studies``
package (``run_study``, ``tune``) the way the CLI does, with the server's rules around it:

* **Where they run.** Each study or tune gets a thread and an engine of its own, started
  for it and stopped when it ends: a local pool of ``study_workers`` spawned processes
  (beside the run workers), or the Dask cluster of ``dask_scheduler``
  (``AUV_PPC_DASK_SCHEDULER``). Tunes always use a local pool (``studies.tune``).
* **Where they are stored.** ``<data_dir>/studies.sqlite3``, the file ``auv-ppc study``
  uses in the same data directory (so ``auv-ppc study show ID`` reads a study the server
  ran). The ``studies`` package's tables hold the samples; two tables of this module hold
  what only the server needs: each study's control-token hash and its last status
  (``server_study``), and the tunes (``server_tune``: spec, trials, best).
* **Resuming.** A study's id is the digest of its spec, so POSTing the same spec again
  resumes it, computing only the missing samples (an ended study that is complete is
  returned as it is); ``POST /api/studies/{id}/resume`` does the same by id. When the
  service starts, a study or tune the store says is running (the server stopped under it) is
  marked ``interrupted``. A tune does not resume: the same spec runs again from its first
  trial (TPE with a fixed seed: the same trials).
* **Control.** Creating returns a control token once (only its SHA-256 is stored); cancel
  needs it (``X-Run-Token``, ``?run_token=`` on the websocket) or the admin's token, else 403.
  Cancelling stops the engine at once (its processes are terminated; the samples in flight
  are lost, those stored are kept, and the study is resumable); a tune stops after the trial
  it is in.
* **Limits** (settings): ``max_study_samples`` and ``max_tune_trials`` (a 422 naming the
  field), ``max_concurrent_studies`` server-wide and ``max_studies_per_client`` (a 429 with
  Retry-After: studies are not queued; the client tries again when one ends).
* **Streams.** Each subscriber has its own bounded queue (``ws_queue_messages`` x 16); one
  that falls that far behind is dropped (it can read the rest from the results).
* **Shutdown** cancels every live job and waits for its thread and its engine's processes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import multiprocessing.process
import sqlite3
import tempfile
import threading
import uuid
import weakref
from collections.abc import Iterable, Iterator, MutableMapping
from concurrent.futures import ProcessPoolExecutor
from datetime import UTC, datetime
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError

from server.exceptions import Conflict, Forbidden, InvalidInput, LimitExceeded, NotFound
from server.quotas import who
from server.settings import Settings
from server.tokens import RUN_TOKEN_HEADER, RUN_TOKEN_PARAM, matches, new_token, token_hash
from sim_core.cache import code_digest
from sim_core.scenario import Scenario
from studies.engines import DaskEngine, LocalEngine, SampleResult
from studies.kpis import KPI_COLUMNS, summarise, wilson
from studies.runner import results_header, run_study, write_results_csv
from studies.spec import Study
from studies.store import StudyStore, UnknownStudy
from studies.tune import TuneSpec, best_scenario, tune

log = logging.getLogger("auv_ppc.studies")

#: the KPIs a stream's sample message carries (the rest are in the results)
STREAM_KPIS = ("status", "end_cause", "held", "min_funnel_margin", "iae_norm", "t_end")
#: how far (messages) a stream's subscriber may fall behind, per ws_queue_messages
QUEUE_FACTOR = 16
#: a 429 for a busy server says to try again in this long (a study's length is unknown)
RETRY_AFTER_S = 10.0
#: a stopped job's thread and processes get this long before shutdown goes on without them
STOP_TIMEOUT_S = 30.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS server_study (
    study_id TEXT PRIMARY KEY,
    control_hash TEXT,
    client TEXT,
    status TEXT,
    error TEXT
);
CREATE TABLE IF NOT EXISTS server_tune (
    id TEXT PRIMARY KEY,
    spec TEXT NOT NULL,
    created TEXT NOT NULL,
    status TEXT NOT NULL,
    control_hash TEXT,
    client TEXT,
    trials TEXT NOT NULL DEFAULT '[]',
    best TEXT,
    error TEXT
);
"""


class JobStatus(StrEnum):
    """A study's or a tune's status (defined once; the UI decides from it)."""

    RUNNING = "running"
    FINISHED = "finished"
    INTERRUPTED = "interrupted"  # the server stopped under it (resumable)
    CANCELLED = "cancelled"  # a client cancelled it (resumable)
    FAILED = "failed"  # an error (``error`` says which)


# --- models -------------------------------------------------------------------------------


class StudyLinks(BaseModel):
    self: str
    results: str = Field(description="JSON rows; CSV with Accept: text/csv or ?format=csv")
    ws: str = Field(description="websocket path of the progress stream")


class StudySummary(BaseModel):
    samples: int = Field(description="samples stored")
    held: int = Field(description="samples in which every funnel held to the end")
    fraction_held: float | None
    fraction_held_ci95: tuple[float, float] = Field(description="Wilson score interval, 95 %")
    end_causes: dict[str, int]
    kpis: dict[str, dict[str, float | int]] = Field(description="per KPI: n, min, mean, q05..q95, max")
    text: str = Field(description="the fraction held, in words")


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


class TrialView(BaseModel):
    trial: int
    params: dict[str, float]
    objective: float | None = Field(description="None: not finite (a scenario gave no value)")
    feasible: bool
    best: float | None = Field(description="the best feasible objective so far, after this trial")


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


def held_text(held: int, n: int, lo: float, hi: float) -> str:
    """The fraction held, in words: "held in 3 of 4 samples (75 %; 95 % interval 30-95 %)"."""
    if n == 0:
        return "no samples yet"
    return (
        f"held in {held} of {n} sample{'s' if n != 1 else ''} ({100 * held / n:.0f} %; "
        f"95 % interval {100 * lo:.0f}-{100 * hi:.0f} %)"
    )


def held_words(held: int, n: int) -> str:
    """:func:`held_text` with its Wilson interval (a dashboard's running count)."""
    lo, hi = wilson(held, n)
    return held_text(held, n, lo, hi)


def _finite(v: float | None) -> float | None:
    return v if v is not None and math.isfinite(v) else None


# --- streams ------------------------------------------------------------------------------


class JobSubscription:
    """One watcher's bounded queue of stream messages (dicts); ``None`` ends it. Used from
    the event loop only. A watcher more than ``limit`` messages behind is dropped."""

    def __init__(self, limit: int):
        self.limit = limit
        self.queue: asyncio.Queue[dict[str, Any] | None] = asyncio.Queue()
        self.dropped: str | None = None
        self.closed = False

    def put(self, msg: dict[str, Any]) -> None:
        if self.closed:
            return
        if self.queue.qsize() >= self.limit:
            self.dropped = (
                f"this client fell {self.limit} messages behind the stream; read the results instead"
            )
            self.end()
            return
        self.queue.put_nowait(msg)

    def end(self) -> None:
        if not self.closed:
            self.closed = True
            self.queue.put_nowait(None)

    async def get(self) -> dict[str, Any] | None:
        return await self.queue.get()


class _Cancelled(Exception):
    """Raised inside a job's thread when it is cancelled."""


class _Job:
    """A live study or tune: its thread, its cancel flag, its watchers (event loop only)."""

    def __init__(self, kind: Literal["study", "tune"], job_id: str, client: str | None):
        self.kind = kind
        self.id = job_id
        self.client = client
        self.cancel = threading.Event()
        self.stopping = False  # cancelled by the server's shutdown: interrupted, not cancelled
        self.thread: threading.Thread | None = None
        self.engine: _ServerEngine | None = None
        self.subscribers: set[JobSubscription] = set()
        self.done = asyncio.Event()
        # a tune's trials so far (appended on the event loop)
        self.trials: list[TrialView] = []

    def publish(self, msg: dict[str, Any]) -> None:
        for sub in list(self.subscribers):
            sub.put(msg)
            if sub.closed:
                self.subscribers.discard(sub)


class _ServerEngine(LocalEngine):
    """The local engine of one server job: it keeps the processes of every pool it made (to
    wait for them at the end), and makes no new pool once its job is cancelled: a cancel
    terminates the workers, the pool breaks, and the study stops there instead of
    resubmitting its samples."""

    def __init__(self, workers: int, cancel: threading.Event):
        super().__init__(workers)
        self.cancel = cancel
        self._procs: list[MutableMapping[int, Any]] = []
        self._pools: list[ProcessPoolExecutor] = []
        self._lock = threading.Lock()

    def _pool(self) -> ProcessPoolExecutor:
        if self.cancel.is_set():
            raise _Cancelled()
        pool = super()._pool()
        with self._lock:
            self._pools.append(pool)
            # the executor's process table (filled in place as it launches them; the
            # executor drops its own reference at shutdown, this one keeps the processes)
            self._procs.append(pool._processes)
        return pool

    def processes(self) -> list[multiprocessing.process.BaseProcess]:
        with self._lock:
            return [p for table in self._procs for p in list(table.values())]

    def terminate(self) -> None:
        """Stop every worker now (from any thread): the cancel."""
        for p in self.processes():
            with contextlib.suppress(OSError, ValueError, AttributeError):
                p.terminate()

    def reap(self, timeout: float) -> None:
        """Wait for every process this engine started to end (killed after ``timeout``)."""
        for p in self.processes():
            with contextlib.suppress(ValueError, AssertionError):
                p.join(timeout)
                if p.is_alive():
                    p.kill()
                    p.join(5)


class _Watched:
    """An engine's results with the job's cancel checked after each (the Dask engine's cancel:
    its iterator cancels the tasks in flight when closed)."""

    def __init__(self, engine: Any, cancel: threading.Event):
        self.engine = engine
        self.workers = engine.workers
        self.cancel = cancel
        self.iterators: list[Iterator[SampleResult]] = []

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]:
        it = self.engine.map(spec_json, indices)
        self.iterators.append(it)
        return it

    def close(self) -> None:
        for it in self.iterators:
            close = getattr(it, "close", None)
            if close is not None:
                close()


# --- the service --------------------------------------------------------------------------

_SERVICES: weakref.WeakKeyDictionary[Any, StudyService] = weakref.WeakKeyDictionary()


def studies_for(run_service: Any) -> StudyService | None:
    """The study service started beside ``run_service`` (the dashboard's way to it), if any."""
    return _SERVICES.get(run_service)


class StudyService:
    """Studies and tunes of one server (module docstring)."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.path = settings.study_database_path
        self.jobs: dict[str, _Job] = {}
        self.loop: asyncio.AbstractEventLoop | None = None

    # --- start and stop -----------------------------------------------------------------

    def attach(self, run_service: Any) -> None:
        """Make this service findable from ``run_service`` (:func:`studies_for`)."""
        _SERVICES[run_service] = self

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._open)

    def _open(self) -> None:
        with StudyStore(self.path) as store:
            for sid in store.ids():
                if store.info(sid)["status"] == "running":  # the server stopped under it
                    store.set_status(sid, "interrupted")
        with self._db() as db:
            db.execute("UPDATE server_study SET status = 'interrupted' WHERE status = 'running'")
            db.execute("UPDATE server_tune SET status = 'interrupted' WHERE status = 'running'")

    async def stop(self) -> None:
        """Cancel every live job; wait for its thread and its engine's processes."""
        jobs = list(self.jobs.values())
        for job in jobs:
            job.stopping = True
            self._cancel_now(job)
        for job in jobs:
            if job.thread is not None:
                await asyncio.to_thread(job.thread.join, STOP_TIMEOUT_S)
                if job.thread.is_alive():
                    log.warning("%s %s did not stop within %g s", job.kind, job.id, STOP_TIMEOUT_S)

    @contextlib.contextmanager
    def _db(self) -> Iterator[sqlite3.Connection]:
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        db = sqlite3.connect(self.path, timeout=30.0)
        try:
            db.executescript(_SCHEMA)
            with db:
                yield db
        finally:
            db.close()

    # --- limits -------------------------------------------------------------------------

    def _admit(self, client: str | None) -> None:
        limit = self.settings.max_concurrent_studies
        if len(self.jobs) >= limit:
            raise LimitExceeded(
                f"the server is running {len(self.jobs)} studies or tunes, the most it runs at once "
                f"(max_concurrent_studies = {limit}); try again when one ends",
                limit="max_concurrent_studies",
                retry_after=RETRY_AFTER_S,
            )
        per_client = self.settings.max_studies_per_client
        if client is not None:
            mine = sum(1 for j in self.jobs.values() if j.client == client)
            if mine >= per_client:
                raise LimitExceeded(
                    f"{who(client)} has {mine} studies or tunes running, the most one client may "
                    f"(max_studies_per_client = {per_client}); cancel one or wait for it to end",
                    limit="max_studies_per_client",
                    retry_after=RETRY_AFTER_S,
                )

    # --- studies ------------------------------------------------------------------------

    async def create_study(self, study: Study, client: str | None = None) -> StudyCreated:
        """Start ``study`` (or resume it: the same spec has the same id). Conflict if it is
        running; an ended, complete one is returned as it is (with a fresh control token)."""
        limit = self.settings.max_study_samples
        if study.n_samples > limit:
            raise InvalidInput(
                [
                    (
                        ("body", "samples"),
                        f"the study has {study.n_samples} samples (grid points x samples); this server "
                        f"runs at most {limit} (max_study_samples)",
                    )
                ]
            )
        sid = study.id
        if sid in self.jobs:
            raise Conflict(f"study {sid} is running already (the same spec); watch it at /ws/studies/{sid}")
        stored = await asyncio.to_thread(self._stored_count, sid)
        complete = stored is not None and stored >= study.n_samples
        token = new_token()
        if complete:
            await asyncio.to_thread(self._save_control, sid, token_hash(token), client, None)
            view = await self.get_study(sid)
            return StudyCreated(**dict(view), control_token=token, resumed=True)
        if sid in self.jobs:  # again: another request may have started it meanwhile
            raise Conflict(f"study {sid} is running already (the same spec); watch it at /ws/studies/{sid}")
        self._admit(client)
        job = self._launch_study(study, client)
        try:
            await asyncio.to_thread(self._record, study)
            await asyncio.to_thread(self._save_control, sid, token_hash(token), client, JobStatus.RUNNING)
        except BaseException:
            self.jobs.pop(sid, None)
            raise
        self._start_thread(job, self._study_thread, study)
        view = await self.get_study(sid)
        return StudyCreated(**dict(view), control_token=token, resumed=stored is not None)

    async def resume_study(self, study_id: str, client: str | None = None) -> StudyView:
        """Resume a stored study by id (its control was checked by the caller)."""
        study = await asyncio.to_thread(self._study, study_id)
        if study_id in self.jobs:
            raise Conflict(f"study {study_id} is running already")
        stored = await asyncio.to_thread(self._stored_count, study_id)
        if stored is not None and stored >= study.n_samples:
            raise Conflict(f"study {study_id} is complete: nothing to resume")
        if study.id != study_id:  # a spec stored by another version of the simulation
            raise Conflict(
                f"study {study_id} was computed by another version of the simulation; POST its spec "
                "to run it again here"
            )
        if study_id in self.jobs:  # checked after the reads: nothing awaits from here to the launch
            raise Conflict(f"study {study_id} is running already")
        self._admit(client)
        job = self._launch_study(study, client)
        try:
            await asyncio.to_thread(self._record, study)
            await asyncio.to_thread(self._save_status, study_id, JobStatus.RUNNING, None)
        except BaseException:
            self.jobs.pop(study_id, None)
            raise
        self._start_thread(job, self._study_thread, study)
        return await self.get_study(study_id)

    def _launch_study(self, study: Study, client: str | None) -> _Job:
        job = _Job("study", study.id, client)
        self.jobs[job.id] = job
        return job

    def _record(self, study: Study) -> None:
        """The study in the store, status running, before its thread starts (run_study
        records it again: a no-op), so that its view exists from the create response on."""
        with StudyStore(self.path) as store:
            store.create(study, code_digest())

    def _start_thread(self, job: _Job, target: Any, spec: Any) -> None:
        job.thread = threading.Thread(
            target=target, args=(job, spec), name=f"auv-ppc-{job.kind}-{job.id}", daemon=True
        )
        job.thread.start()

    def _stored_count(self, sid: str) -> int | None:
        with StudyStore(self.path) as store:
            try:
                return int(store.info(sid)["done"])
            except UnknownStudy:
                return None

    def _study(self, sid: str) -> Study:
        with StudyStore(self.path) as store:
            try:
                return store.study(sid)
            except UnknownStudy:
                raise NotFound(f"no study with id {sid!r}") from None

    def _save_control(self, sid: str, digest: str, client: str | None, status: JobStatus | None) -> None:
        with self._db() as db:
            db.execute(
                "INSERT INTO server_study (study_id, control_hash, client, status, error) "
                "VALUES (?, ?, ?, ?, NULL) ON CONFLICT(study_id) DO UPDATE SET "
                "control_hash = excluded.control_hash, client = excluded.client, "
                "status = COALESCE(excluded.status, server_study.status), "
                "error = CASE WHEN excluded.status IS NULL THEN server_study.error ELSE NULL END",
                (sid, digest, client, None if status is None else str(status)),
            )

    def _save_status(self, sid: str, status: JobStatus, error: str | None) -> None:
        with self._db() as db:
            db.execute(
                "INSERT INTO server_study (study_id, status, error) VALUES (?, ?, ?) "
                "ON CONFLICT(study_id) DO UPDATE SET status = excluded.status, error = excluded.error",
                (sid, str(status), error),
            )

    def _engine(self, cancel: threading.Event) -> tuple[Any, _ServerEngine | None]:
        if self.settings.dask_scheduler:
            return DaskEngine(self.settings.dask_scheduler), None
        local = _ServerEngine(self.settings.study_workers, cancel)
        return local, local

    def _study_thread(self, job: _Job, study: Study) -> None:
        """The study's thread: its engine, run_study, the final status."""
        sid = study.id
        status, error = JobStatus.FAILED, None
        engine: Any = None
        watched: _Watched | None = None
        store: StudyStore | None = None

        def on_sample(
            index: int, values: dict[str, Any], kpis: dict[str, Any], stored: int, total: int
        ) -> None:
            msg = {
                "type": "sample",
                "study_id": sid,
                "index": index,
                "values": values,
                "kpis": {k: kpis.get(k) for k in STREAM_KPIS},
                "stored": stored,
                "total": total,
            }
            self._from_thread(job.publish, msg)
            if job.cancel.is_set():
                raise _Cancelled()

        try:
            store = StudyStore(self.path)
            engine, local = self._engine(job.cancel)
            job.engine = local
            if local is not None:
                local.start()  # every worker up and its simulation loaded
            if job.cancel.is_set():
                raise _Cancelled()
            watched = _Watched(engine, job.cancel)
            run_study(study, store, watched, on_sample=on_sample)
            status = JobStatus.FINISHED if store.count(sid) >= study.n_samples else JobStatus.INTERRUPTED
        except Exception as exc:
            if job.cancel.is_set():
                status = JobStatus.INTERRUPTED if job.stopping else JobStatus.CANCELLED
            else:
                log.exception("study %s failed", sid)
                error = f"{type(exc).__name__}: {exc}"[:2000]
        finally:
            if watched is not None:
                watched.close()
            with contextlib.suppress(Exception):
                if engine is not None:
                    engine.close()
            if job.engine is not None:
                job.engine.reap(STOP_TIMEOUT_S)
            with contextlib.suppress(sqlite3.Error, OSError):
                if store is not None:
                    if status is JobStatus.FAILED:
                        store.set_status(sid, "failed")
                    elif status is not JobStatus.FINISHED:
                        store.set_status(sid, "interrupted")
                    store.close()
                self._save_status(sid, status, error)
            self._from_thread(self._ended, job)

    def _from_thread(self, fn: Any, *args: Any) -> None:
        assert self.loop is not None
        with contextlib.suppress(RuntimeError):  # the loop has closed: nobody is watching
            self.loop.call_soon_threadsafe(fn, *args)

    def _ended(self, job: _Job) -> None:  # on the event loop
        self.jobs.pop(job.id, None)
        job.done.set()
        asyncio.ensure_future(self._final(job))

    async def _final(self, job: _Job) -> None:
        try:
            view: BaseModel = await (self.get_study(job.id) if job.kind == "study" else self.get_tune(job.id))
            msg = {"type": "status", "final": True, **view.model_dump(mode="json")}
        except Exception as exc:  # pragma: no cover - storage gone at shutdown
            msg = {"type": "status", "final": True, "id": job.id, "status": "failed", "error": str(exc)}
        job.publish(msg)
        for sub in list(job.subscribers):
            sub.end()
        job.subscribers.clear()

    def _status_of(self, sid: str, stored_status: str, saved: tuple[Any, ...] | None) -> JobStatus:
        if sid in self.jobs:
            return JobStatus.RUNNING
        if saved is not None and saved[0] in (JobStatus.CANCELLED, JobStatus.FAILED):
            return JobStatus(saved[0])
        if stored_status == "running":  # no thread here runs it: another process does, or none
            return JobStatus.INTERRUPTED
        return JobStatus(stored_status)

    def _read_view(self, sid: str) -> StudyView:
        with StudyStore(self.path) as store:
            try:
                info = store.info(sid)
            except UnknownStudy:
                raise NotFound(f"no study with id {sid!r}") from None
            study = Study.model_validate_json(info["spec"])
            summ = summarise(kp for _, _, kp in store.samples(sid))
        with self._db() as db:
            saved = db.execute("SELECT status, error FROM server_study WHERE study_id = ?", (sid,)).fetchone()
        lo, hi = summ["fraction_held_ci95"]
        summary = StudySummary(
            samples=summ["samples"],
            held=summ["held"],
            fraction_held=summ["fraction_held"],
            fraction_held_ci95=(lo, hi),
            end_causes=summ["end_causes"],
            kpis=summ["kpis"],
            text=held_text(summ["held"], summ["samples"], lo, hi),
        )
        return StudyView(
            id=sid,
            name=study.name,
            status=self._status_of(sid, info["status"], saved),
            created=info["created"],
            stored=info["done"],
            total=info["n_samples"],
            axes=study.columns,
            code_matches=info["code"] == code_digest(),
            error=saved[1] if saved is not None else None,
            summary=summary,
            links=study_links(sid),
        )

    async def get_study(self, study_id: str) -> StudyView:
        return await asyncio.to_thread(self._read_view, study_id)

    async def list_studies(self) -> StudiesPage:
        def read() -> list[str]:
            with StudyStore(self.path) as store:
                return list(reversed(store.ids()))

        ids = await asyncio.to_thread(read)
        views = [await self.get_study(sid) for sid in ids]
        return StudiesPage(data=views, count=len(views))

    async def study_spec(self, study_id: str) -> Study:
        return await asyncio.to_thread(self._study, study_id)

    async def sample_scenario(self, study_id: str, index: int) -> Scenario:
        """The Scenario of sample ``index`` (to replay it as a run)."""
        study = await self.study_spec(study_id)
        if not 0 <= index < study.n_samples:
            raise NotFound(f"study {study_id} has samples 0 to {study.n_samples - 1}, not {index}")
        try:
            return study.scenario(index)
        except (ValueError, ValidationError) as exc:
            raise Conflict(f"sample {index} makes no valid Scenario: {exc}") from None

    async def results(self, study_id: str, offset: int = 0, limit: int | None = None) -> StudyResults:
        """The stored samples as rows of results.csv's columns (values as JSON, not text)."""

        def read() -> StudyResults:
            with StudyStore(self.path) as store:
                try:
                    study = store.study(study_id)
                except UnknownStudy:
                    raise NotFound(f"no study with id {study_id!r}") from None
                rows: list[list[Any]] = []
                n = 0
                for index, values, kpis in store.samples(study_id):
                    if n >= offset and (limit is None or len(rows) < limit):
                        rows.append(
                            [
                                index,
                                *(values.get(c) for c in study.columns),
                                *(kpis.get(c) for c in KPI_COLUMNS),
                            ]
                        )
                    n += 1
                return StudyResults(
                    id=study_id, columns=results_header(study), rows=rows, count=n, offset=offset
                )

        return await asyncio.to_thread(read)

    async def results_csv(self, study_id: str) -> Path:
        """results.csv (``write_results_csv``: the CLI's file) in a temporary file; the caller
        deletes it."""

        def write() -> Path:
            fd, name = tempfile.mkstemp(prefix=f"study-{study_id}-", suffix=".csv")
            path = Path(name)
            with open(fd, "w"):
                pass
            try:
                with StudyStore(self.path) as store:
                    write_results_csv(path, store, study_id)
            except UnknownStudy:
                path.unlink(missing_ok=True)
                raise NotFound(f"no study with id {study_id!r}") from None
            except BaseException:
                path.unlink(missing_ok=True)
                raise
            return path

        return await asyncio.to_thread(write)

    # --- control ------------------------------------------------------------------------

    async def authorize(
        self, kind: Literal["study", "tune"], job_id: str, token: str | None, *, admin: bool
    ) -> None:
        """NotFound for no such study or tune; Forbidden without its control token (or admin)."""

        def read() -> tuple[bool, str | None]:
            if kind == "study":
                if self._stored_count(job_id) is None:
                    return False, None
                with self._db() as db:
                    row = db.execute(
                        "SELECT control_hash FROM server_study WHERE study_id = ?", (job_id,)
                    ).fetchone()
            else:
                with self._db() as db:
                    row = db.execute(
                        "SELECT control_hash FROM server_tune WHERE id = ?", (job_id,)
                    ).fetchone()
                if row is None:
                    return False, None
            return True, None if row is None else row[0]

        known, digest = await asyncio.to_thread(read)
        if not known:
            raise NotFound(f"no {kind} with id {job_id!r}")
        if admin or matches(token, digest):
            return
        if token is not None:
            raise Forbidden(f"{kind} {job_id}: the control token sent is not this {kind}'s")
        raise Forbidden(
            f"{kind} {job_id}: cancelling or resuming needs its control_token (header "
            f"{RUN_TOKEN_HEADER}, or ?{RUN_TOKEN_PARAM}= on its websocket) or the server's token; "
            "without one a client may watch it and read its results only"
        )

    def _cancel_now(self, job: _Job) -> None:
        job.cancel.set()
        if job.engine is not None:
            job.engine.terminate()

    async def cancel(self, kind: Literal["study", "tune"], job_id: str) -> BaseModel:
        """Cancel a live study or tune (Conflict if it has ended); returns its view once its
        thread has stopped."""
        job = self.jobs.get(job_id)
        if job is None or job.kind != kind:
            view = await (self.get_study(job_id) if kind == "study" else self.get_tune(job_id))
            raise Conflict(f"{kind} {job_id} is {view.status}, not running: nothing to cancel")
        self._cancel_now(job)
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(job.done.wait(), STOP_TIMEOUT_S)
        return await (self.get_study(job_id) if kind == "study" else self.get_tune(job_id))

    def engine_pids(self, job_id: str) -> list[int]:
        """The processes of a live job's local engine (the shutdown test watches them)."""
        job = self.jobs.get(job_id)
        if job is None or job.engine is None:
            return []
        return [p.pid for p in job.engine.processes() if p.pid is not None]

    # --- streams ------------------------------------------------------------------------

    async def subscribe(
        self, kind: Literal["study", "tune"], job_id: str
    ) -> tuple[dict[str, Any], JobSubscription]:
        """The stream's first message (``hello``: the view now) and a subscription to what
        follows (ended at once, after a final ``status``, for a job that is not running)."""
        sub = JobSubscription(self.settings.ws_queue_messages * QUEUE_FACTOR)
        job = self.jobs.get(job_id)
        live = job is not None and job.kind == kind
        if job is not None and live:
            job.subscribers.add(sub)  # before the read: nothing published meanwhile is missed
        try:
            view: StudyView | TuneView = await (
                self.get_study(job_id) if kind == "study" else self.get_tune(job_id)
            )
        except BaseException:
            if job is not None:
                job.subscribers.discard(sub)
            raise
        if not live:
            sub.put({"type": "status", "final": True, **view.model_dump(mode="json")})
            sub.end()
        return {"type": "hello", **view.model_dump(mode="json")}, sub

    def unsubscribe(self, job_id: str, sub: JobSubscription) -> None:
        job = self.jobs.get(job_id)
        if job is not None:
            job.subscribers.discard(sub)
        sub.end()

    # --- tunes --------------------------------------------------------------------------

    async def create_tune(self, spec: TuneSpec, client: str | None = None) -> TuneCreated:
        limit = self.settings.max_tune_trials
        if spec.trials > limit:
            raise InvalidInput(
                [
                    (
                        ("body", "trials"),
                        f"{spec.trials} trials; this server runs at most {limit} (max_tune_trials)",
                    )
                ]
            )
        self._admit(client)
        job = _Job("tune", uuid.uuid4().hex[:12], client)
        token = new_token()
        created = datetime.now(UTC).isoformat()

        def save() -> None:
            with self._db() as db:
                db.execute(
                    "INSERT INTO server_tune (id, spec, created, status, control_hash, client) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    (
                        job.id,
                        spec.model_dump_json(),
                        created,
                        str(JobStatus.RUNNING),
                        token_hash(token),
                        client,
                    ),
                )

        self.jobs[job.id] = job
        try:
            await asyncio.to_thread(save)
        except BaseException:
            self.jobs.pop(job.id, None)
            raise
        self._start_thread(job, self._tune_thread, spec)
        view = await self.get_tune(job.id)
        return TuneCreated(**dict(view), control_token=token)

    def _tune_thread(self, job: _Job, spec: TuneSpec) -> None:
        status, error = JobStatus.FAILED, None
        best: dict[str, Any] | None = None
        trials: list[dict[str, Any]] = []

        def on_trial(
            number: int, params: dict[str, float], value: float, feasible: bool, best_so_far: float | None
        ) -> None:
            row = TrialView(
                trial=number,
                params=params,
                objective=_finite(value),
                feasible=feasible,
                best=_finite(best_so_far),
            )
            trials.append(row.model_dump(mode="json"))
            self._from_thread(self._trial, job, row)
            if job.cancel.is_set():
                raise _Cancelled()

        try:
            result = tune(spec, workers=self.settings.study_workers, on_trial=on_trial, isolate=True)
            best = result["best"]
            status = JobStatus.FINISHED
        except Exception as exc:
            if job.cancel.is_set():
                status = JobStatus.INTERRUPTED if job.stopping else JobStatus.CANCELLED
            else:
                log.exception("tune %s failed", job.id)
                error = f"{type(exc).__name__}: {exc}"[:2000]
        finally:
            if best is None and trials:  # stopped early: the best feasible trial so far
                feasible = [t for t in trials if t["feasible"] and t["objective"] is not None]
                if feasible:
                    b = min(feasible, key=lambda t: t["objective"])
                    best = {"trial": b["trial"], "params": b["params"], "objective": b["objective"]}
            with contextlib.suppress(sqlite3.Error, OSError), self._db() as db:
                db.execute(
                    "UPDATE server_tune SET status = ?, trials = ?, best = ?, error = ? WHERE id = ?",
                    (
                        str(status),
                        json.dumps(trials),
                        None if best is None else json.dumps(_best_row(best)),
                        error,
                        job.id,
                    ),
                )
            self._from_thread(self._ended, job)

    def _trial(self, job: _Job, row: TrialView) -> None:  # on the event loop
        job.trials.append(row)
        job.publish({"type": "trial", "tune_id": job.id, **row.model_dump(mode="json")})

    def _read_tune(self, tune_id: str) -> tuple[TuneSpec, dict[str, Any]]:
        with self._db() as db:
            row = db.execute(
                "SELECT spec, created, status, trials, best, error FROM server_tune WHERE id = ?", (tune_id,)
            ).fetchone()
        if row is None:
            raise NotFound(f"no tune with id {tune_id!r}")
        spec = TuneSpec.model_validate_json(row[0])
        keys = ("created", "status", "trials", "best", "error")
        rec = dict(zip(keys, row[1:]))
        rec["trials"] = json.loads(rec["trials"])
        rec["best"] = None if rec["best"] is None else json.loads(rec["best"])
        return spec, rec

    async def get_tune(self, tune_id: str) -> TuneView:
        spec, rec = await asyncio.to_thread(self._read_tune, tune_id)
        job = self.jobs.get(tune_id)
        if job is not None and job.kind == "tune":
            trials = list(job.trials)
            status = JobStatus.RUNNING
        else:
            trials = [TrialView(**t) for t in rec["trials"]]
            status = JobStatus(rec["status"])
        best: TrialView | None = None
        feasible = [t for t in trials if t.feasible and t.objective is not None]
        if feasible:
            best = min(feasible, key=lambda t: t.objective if t.objective is not None else math.inf)
        return TuneView(
            id=tune_id,
            status=status,
            created=rec["created"],
            objective=spec.objective,
            trials_done=len(trials),
            trials_total=spec.trials,
            best=best,
            trials=trials,
            error=rec["error"],
            links=tune_links(tune_id),
        )

    async def list_tunes(self) -> TunesPage:
        def ids() -> list[str]:
            with self._db() as db:
                return [r[0] for r in db.execute("SELECT id FROM server_tune ORDER BY created DESC")]

        views = [await self.get_tune(t) for t in await asyncio.to_thread(ids)]
        return TunesPage(data=views, count=len(views))

    async def best_scenario(self, tune_id: str) -> Scenario:
        """The best feasible gains so far as a preset-like Scenario (NotFound without one)."""
        spec, _ = await asyncio.to_thread(self._read_tune, tune_id)
        view = await self.get_tune(tune_id)
        if view.best is None or view.best.objective is None:
            raise NotFound(
                f"tune {tune_id} has no feasible trial yet ({view.trials_done} of {view.trials_total} "
                f"done, status {view.status})"
            )
        return best_scenario(spec, view.best.params, view.best.objective)


def _best_row(best: dict[str, Any]) -> dict[str, Any]:
    return {"trial": best["trial"], "params": best["params"], "objective": _finite(best.get("objective"))}
