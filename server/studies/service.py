"""The study service: the one typed API that REST, the websocket and the dashboard use for
studies and tunes.

Every method takes and returns the models of :mod:`server.studies.views` (and the
messages of :mod:`server.studies.streams`)::

    service = StudyService(settings)
    await service.start()
    created = await service.create_study(study, client=key)    # -> StudyCreated (a StudyView)
    hello, sub = await service.subscribe("study", created.id)   # Hello, then SampleStored..., Final
    await service.authorize("study", created.id, created.control_token, admin=False)
    view = await service.cancel("study", created.id)            # -> StudyView
    tuned = await service.create_tune(spec)                     # -> TuneCreated; TrialDone...
    await service.stop()

It sits on the ``studies`` package (``run_study``, ``tune``) the way the CLI does, with the
server's rules around it; the parts are modules of their own: the views
(:mod:`~server.studies.views`), the streams (:mod:`~server.studies.streams`), the jobs and
their threads (:mod:`~server.studies.jobs`), the server's tables
(:mod:`~server.studies.store`). Call it from the event loop it was started on; reads run
in threads (``asyncio.to_thread``), a job's work in its own thread.

* **Where they are stored.** ``<data_dir>/studies.sqlite3``, the file ``auv-ppc study``
  uses in the same data directory (so ``auv-ppc study show ID`` reads a study the server
  ran).
* **Resuming.** A study's id is the digest of its spec, so creating the same spec again
  resumes it, computing only the missing samples (an ended study that is complete is
  returned as it is); :meth:`StudyService.resume_study` does the same by id. When the
  service starts, a study or tune the store says is running (the server stopped under it) is
  marked ``interrupted``. A tune does not resume: the same spec runs again from its first
  trial (TPE with a fixed seed: the same trials).
* **Control.** Creating returns a control token once (only its SHA-256 is stored);
  :meth:`StudyService.authorize` asks for it (or the admin's) before a cancel. Cancelling
  stops the engine at once (its processes are terminated; the samples in flight are lost,
  those stored are kept, and the study is resumable); a tune stops after the trial it is in.
* **Limits** (settings): ``max_study_samples`` and ``max_tune_trials`` (InvalidInput naming
  the field), ``max_concurrent_studies`` server-wide and ``max_studies_per_client``
  (LimitExceeded with a retry time: studies are not queued).
* **Fair use** (:mod:`~server.studies.fair`): the running studies and tunes take the
  ``study_workers``' turns client by client, a batch (or a tune's scenario) each in turn,
  and each client's turns are charged to its ``study_cpu_budget_s`` a day: beyond, its study
  ends ``interrupted`` (resumable), as does its tune (its trials so far kept), and a new one
  is a LimitExceeded until the budget frees.
* **Streams.** Each subscriber has its own bounded queue (``ws_queue_messages`` x 16); one
  that falls that far behind is dropped (it can read the rest from the results).
* **Checks** (:mod:`~server.studies.checks`): a posted spec's per-value checks run in a
  checker process, within ``spec_check_budget_s`` (:meth:`StudyService.check_values`); one
  past it is killed.
* **Shutdown** cancels every live job and waits for its thread and its engine's processes,
  and ends the spec checkers.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sqlite3
import tempfile
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from server.exceptions import Conflict, Forbidden, InvalidInput, LimitExceeded, NotFound, StorageFull
from server.quotas import owner_of, who
from server.settings import Settings
from server.studies.checks import SpecChecks
from server.studies.fair import FairShare
from server.studies.jobs import STOP_TIMEOUT_S, Job, JobContext, run_study_job, run_tune_job
from server.studies.store import ServerStore, StudyRecord
from server.studies.streams import QUEUE_FACTOR, Final, Hello, JobSubscription
from server.studies.views import (
    JobKind,
    JobStatus,
    StudiesPage,
    StudyCreated,
    StudyResults,
    StudyView,
    TrialView,
    TuneCreated,
    TunesPage,
    TuneView,
    best_trial,
    study_links,
    study_summary,
    tune_links,
)
from server.tokens import RUN_TOKEN_HEADER, RUN_TOKEN_PARAM, matches, new_token, token_hash
from sim_core.cache import code_digest
from sim_core.scenario import Scenario
from studies.kpis import KPI_COLUMNS, summarise
from studies.runner import results_header, write_results_csv
from studies.spec import Study
from studies.store import StudyStore, UnknownStudy
from studies.tune import TuneSpec, best_scenario

log = logging.getLogger("auv_ppc.studies")

#: a 429 for a busy server says to try again in this long (a study's length is unknown)
RETRY_AFTER_S = 10.0


class StudyService:
    """Studies and tunes of one server (module docstring)."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.path = settings.study_database_path
        self.store = ServerStore(self.path)
        #: the study store's pages in use, bytes (what it counts in ``max_storage_mb``):
        #: measured at start, before a study or tune is admitted, when one ends or is deleted
        self.used_bytes = 0
        #: the run database's pages in use (the app sets it: the run service's storage), the
        #: rest of what the quota counts
        self.run_bytes: Callable[[], int] = lambda: 0
        #: the live jobs by id (event loop only): a job is here from its creation until its
        #: thread has ended and stored its final status
        self.jobs: dict[str, Job] = {}
        self.loop: asyncio.AbstractEventLoop | None = None
        #: the study workers' turns among the clients' studies, and each client's budget
        self.share = FairShare(settings.study_workers, settings.study_cpu_budget_s)
        #: the checker processes that check a posted spec's values (never this interpreter)
        self.checks = SpecChecks(settings.spec_checkers, settings.spec_check_budget_s, settings.worker_nice)

    # --- start and stop -----------------------------------------------------------------

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.checks.start()
        await asyncio.to_thread(self._open)

    def _open(self) -> None:
        with StudyStore(self.path) as studies:
            for sid in studies.ids():
                if studies.info(sid)["status"] == "running":  # the server stopped under it
                    studies.set_status(sid, "interrupted")
        self.store.open()
        self.store.mark_interrupted()
        self._measure()

    def _measure(self) -> int:
        """The study store's pages in use now, bytes (kept in :attr:`used_bytes`); a thread's."""
        try:
            uri = Path(self.path).resolve().as_uri() + "?mode=ro"  # (as_uri escapes ? and #)
            db = sqlite3.connect(uri, uri=True, timeout=5.0)
        except sqlite3.Error:
            return self.used_bytes
        try:
            pages = db.execute("PRAGMA page_count").fetchone()[0]
            free = db.execute("PRAGMA freelist_count").fetchone()[0]
            size = db.execute("PRAGMA page_size").fetchone()[0]
        except sqlite3.Error:
            return self.used_bytes
        finally:
            db.close()
        self.used_bytes = (pages - free) * size
        return self.used_bytes

    async def _storage_room(self) -> None:
        """Room in the storage quota (``max_storage_mb``, the run database and this store
        together) for a new study or tune, else StorageFull (507). Under storage_policy
        ``retire`` the oldest ended studies are deleted first, until the two fit."""
        quota = int(self.settings.max_storage_mb * 2**20)
        used = await asyncio.to_thread(self._measure)
        if self.run_bytes() + used < quota:
            return
        if self.settings.storage_policy == "retire":
            gone = await asyncio.to_thread(self._retire_oldest, quota - self.run_bytes())
            if gone:
                log.warning("storage quota: retired %d oldest ended studies: %s", len(gone), ", ".join(gone))
            if self.run_bytes() + self.used_bytes < quota:
                return
        runs = self.run_bytes()
        raise StorageFull(
            f"the study store holds {self.used_bytes / 2**20:.1f} MiB and the run database "
            f"{runs / 2**20:.1f} MiB, the storage quota of {quota / 2**20:g} MiB (max_storage_mb): "
            "delete old studies (DELETE /api/studies/ID) or runs"
        )

    def _retire_oldest(self, used_at_most: int) -> list[str]:
        """Delete the oldest ended studies (not a live one) until the store's pages in use
        are below ``used_at_most`` bytes, or none is left; their ids, oldest first."""
        gone: list[str] = []
        with StudyStore(self.path) as studies:
            for sid in studies.ids():
                if self._measure() < used_at_most:
                    break
                if sid in self.jobs:
                    continue
                studies.delete(sid)
                self.store.forget_study(sid)
                gone.append(sid)
        self._measure()
        return gone

    async def stop(self) -> None:
        """Cancel every live job; wait for its thread and its engine's processes. End the
        spec checkers."""
        await self.checks.stop()
        jobs = list(self.jobs.values())
        for job in jobs:
            job.stopping = True
            job.stop_now()
        for job in jobs:
            if job.thread is not None:
                await asyncio.to_thread(job.thread.join, STOP_TIMEOUT_S)
                if job.thread.is_alive():
                    log.warning("%s %s did not stop within %g s", job.kind, job.id, STOP_TIMEOUT_S)

    def running(self) -> list[str]:
        """The ids of the live studies and tunes."""
        return list(self.jobs)

    def is_running(self, kind: JobKind, job_id: str) -> bool:
        job = self.jobs.get(job_id)
        return job is not None and job.kind == kind

    # --- limits -------------------------------------------------------------------------

    def _admit(self, client: str | None) -> None:
        why = self.share.over_budget(client)
        if why is not None:
            raise LimitExceeded(
                f"{who(client) if client else 'this client'} has {why}",
                limit="study_cpu_budget_s",
                retry_after=self.share.retry_after(client) or RETRY_AFTER_S,
            )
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

    # --- jobs' threads --------------------------------------------------------------------

    def _context(self) -> JobContext:
        return JobContext(
            study_path=self.path,
            store=self.store,
            workers=self.settings.study_workers,
            scheduler=self.settings.dask_scheduler,
            share=self.share,
            post=self._from_thread,
            on_end=self._ended,
        )

    def _from_thread(self, fn: Any, *args: Any) -> None:
        assert self.loop is not None
        with contextlib.suppress(RuntimeError):  # the loop has closed: nobody is watching
            self.loop.call_soon_threadsafe(fn, *args)

    def _ended(self, job: Job) -> None:  # on the event loop
        self.jobs.pop(job.id, None)
        job.done.set()
        asyncio.ensure_future(self._final(job))
        asyncio.ensure_future(asyncio.to_thread(self._measure))

    async def _final(self, job: Job) -> None:
        try:
            msg = Final(job.id, await self._view(job.kind, job.id))
        except Exception as exc:  # pragma: no cover - storage gone at shutdown
            msg = Final(job.id, None, str(exc))
        job.publish(msg)
        job.end_streams()

    async def _view(self, kind: JobKind, job_id: str) -> StudyView | TuneView:
        return await (self.get_study(job_id) if kind == "study" else self.get_tune(job_id))

    # --- studies ------------------------------------------------------------------------

    async def check_values(self, study: Study) -> Study:
        """``study`` checked value by value in a checker process (never this interpreter),
        within ``spec_check_budget_s``. Raises ValuesRefused naming the refused values,
        TimeoutError past the budget (the checker is killed and gone first)."""
        return await self.checks.check(study)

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
            await asyncio.to_thread(self.store.save_control, sid, token_hash(token), client, None)
            view = await self.get_study(sid)
            return StudyCreated(**dict(view), control_token=token, resumed=True)
        await self._storage_room()
        if sid in self.jobs:  # again: another request may have started it meanwhile
            raise Conflict(f"study {sid} is running already (the same spec); watch it at /ws/studies/{sid}")
        self._admit(client)
        job = self._launch(Job("study", sid, client))
        try:
            await asyncio.to_thread(self._record, study)
            await asyncio.to_thread(
                self.store.save_control, sid, token_hash(token), client, JobStatus.RUNNING
            )
        except BaseException:
            self.jobs.pop(sid, None)
            raise
        job.start(run_study_job, study, self._context())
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
        await self._storage_room()
        if study_id in self.jobs:  # checked after the reads: nothing awaits from here to the launch
            raise Conflict(f"study {study_id} is running already")
        self._admit(client)
        job = self._launch(Job("study", study_id, client))
        try:
            await asyncio.to_thread(self._record, study)
            await asyncio.to_thread(self.store.save_status, study_id, JobStatus.RUNNING, None)
        except BaseException:
            self.jobs.pop(study_id, None)
            raise
        job.start(run_study_job, study, self._context())
        return await self.get_study(study_id)

    def _launch(self, job: Job) -> Job:
        self.jobs[job.id] = job
        return job

    def _record(self, study: Study) -> None:
        """The study in the store, status running, before its thread starts (run_study
        records it again: a no-op), so that its view exists from the create response on."""
        with StudyStore(self.path) as studies:
            studies.create(study, code_digest())

    def _stored_count(self, sid: str) -> int | None:
        with StudyStore(self.path) as studies:
            try:
                return int(studies.info(sid)["done"])
            except UnknownStudy:
                return None

    def _study(self, sid: str) -> Study:
        with StudyStore(self.path) as studies:
            try:
                return studies.study(sid)
            except UnknownStudy:
                raise NotFound(f"no study with id {sid!r}") from None

    def _status_of(self, sid: str, stored_status: str, saved: StudyRecord | None) -> JobStatus:
        if sid in self.jobs:
            return JobStatus.RUNNING
        if saved is not None and saved.status in (JobStatus.CANCELLED, JobStatus.FAILED):
            return saved.status
        if stored_status == "running":  # no thread here runs it: another process does, or none
            return JobStatus.INTERRUPTED
        return JobStatus(stored_status)

    def _read_view(self, sid: str) -> StudyView:
        with StudyStore(self.path) as studies:
            try:
                info = studies.info(sid)
            except UnknownStudy:
                raise NotFound(f"no study with id {sid!r}") from None
            study = Study.model_validate_json(info["spec"])
            summary = study_summary(summarise(kp for _, _, kp in studies.samples(sid)))
        saved = self.store.study(sid)
        return StudyView(
            id=sid,
            name=study.name,
            status=self._status_of(sid, info["status"], saved),
            created=info["created"],
            stored=info["done"],
            total=info["n_samples"],
            axes=study.columns,
            code_matches=info["code"] == code_digest(),
            error=saved.error if saved is not None else None,
            summary=summary,
            links=study_links(sid),
        )

    async def get_study(self, study_id: str) -> StudyView:
        return await asyncio.to_thread(self._read_view, study_id)

    async def list_studies(self) -> StudiesPage:
        def read() -> list[str]:
            with StudyStore(self.path) as studies:
                return list(reversed(studies.ids()))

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
            with StudyStore(self.path) as studies:
                try:
                    study = studies.study(study_id)
                except UnknownStudy:
                    raise NotFound(f"no study with id {study_id!r}") from None
                rows: list[list[Any]] = []
                n = 0
                for index, values, kpis in studies.samples(study_id):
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
                with StudyStore(self.path) as studies:
                    write_results_csv(path, studies, study_id)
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
        self, kind: JobKind, job_id: str, token: str | None, *, admin: bool, client: str | None = None
    ) -> None:
        """NotFound for no such study or tune; Forbidden without its control token (or admin,
        or being the user who started it: ``client`` is the caller's quota key)."""

        def read() -> tuple[bool, str | None, str | None]:
            if kind == "study":
                if self._stored_count(job_id) is None:
                    return False, None, None
                return (True, *self.store.control(kind, job_id)[1:])
            return self.store.control(kind, job_id)

        known, digest, starter = await asyncio.to_thread(read)
        if not known:
            raise NotFound(f"no {kind} with id {job_id!r}")
        if admin or matches(token, digest):
            return
        owner = owner_of(starter)
        if owner is not None and owner == owner_of(client):
            return
        if token is not None:
            raise Forbidden(f"{kind} {job_id}: the control token sent is not this {kind}'s")
        user = owner_of(client)
        if user is not None:
            raise Forbidden(
                f"{kind} {job_id} was not started by user {user}: cancelling or resuming needs its "
                f"control_token (header {RUN_TOKEN_HEADER}) or the admin's token"
            )
        raise Forbidden(
            f"{kind} {job_id}: cancelling or resuming needs its control_token (header "
            f"{RUN_TOKEN_HEADER}, or ?{RUN_TOKEN_PARAM}= on its websocket) or the server's token; "
            "without one a client may watch it and read its results only"
        )

    async def cancel(self, kind: JobKind, job_id: str) -> StudyView | TuneView:
        """Cancel a live study or tune (Conflict if it has ended); returns its view once its
        thread has stopped."""
        job = self.jobs.get(job_id)
        if job is None or job.kind != kind:
            view = await self._view(kind, job_id)
            raise Conflict(f"{kind} {job_id} is {view.status}, not running: nothing to cancel")
        job.stop_now()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(job.done.wait(), STOP_TIMEOUT_S)
        return await self._view(kind, job_id)

    async def delete_study(self, study_id: str) -> StudyView | None:
        """A running study is cancelled (its view returned, as :meth:`cancel`); an ended one
        is deleted with its samples and its record (None; NotFound if there is none)."""
        job = self.jobs.get(study_id)
        if job is not None and job.kind == "study":
            view = await self.cancel("study", study_id)
            assert isinstance(view, StudyView)
            return view

        def delete() -> bool:
            with StudyStore(self.path) as studies:
                found = studies.delete(study_id)
            self.store.forget_study(study_id)
            self._measure()
            return found

        if not await asyncio.to_thread(delete):
            raise NotFound(f"no study with id {study_id!r}")
        return None

    def engine_pids(self, job_id: str) -> list[int]:
        """The processes of this machine a live study's engine runs (the shutdown test
        watches them)."""
        job = self.jobs.get(job_id)
        if job is None or job.engine is None:
            return []
        return job.engine.worker_pids()

    # --- streams ------------------------------------------------------------------------

    async def subscribe(self, kind: JobKind, job_id: str) -> tuple[Hello, JobSubscription]:
        """The stream's first message (:class:`Hello`: the view now) and a subscription to
        what follows (ended at once, after a :class:`Final`, for a job that is not running)."""
        sub = JobSubscription(self.settings.ws_queue_messages * QUEUE_FACTOR)
        job = self.jobs.get(job_id)
        live = job is not None and job.kind == kind
        if job is not None and live:
            job.subscribers.add(sub)  # before the read: nothing published meanwhile is missed
        try:
            view = await self._view(kind, job_id)
        except BaseException:
            if job is not None:
                job.subscribers.discard(sub)
            raise
        if not live:
            sub.put(Final(job_id, view))
            sub.end()
        return Hello(view), sub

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
        await self._storage_room()
        self._admit(client)
        job = self._launch(Job("tune", uuid.uuid4().hex[:12], client))
        token = new_token()
        created = datetime.now(UTC).isoformat()
        try:
            await asyncio.to_thread(self.store.insert_tune, job.id, spec, created, token_hash(token), client)
        except BaseException:
            self.jobs.pop(job.id, None)
            raise
        job.start(run_tune_job, spec, self._context())
        view = await self.get_tune(job.id)
        return TuneCreated(**dict(view), control_token=token)

    async def get_tune(self, tune_id: str) -> TuneView:
        rec = await asyncio.to_thread(self.store.tune, tune_id)
        if rec is None:
            raise NotFound(f"no tune with id {tune_id!r}")
        job = self.jobs.get(tune_id)
        trials: list[TrialView]
        if job is not None and job.kind == "tune":
            trials, status = list(job.trials), JobStatus.RUNNING
        else:
            trials, status = rec.trials, rec.status
        return TuneView(
            id=tune_id,
            status=status,
            created=rec.created,
            objective=rec.spec.objective,
            trials_done=len(trials),
            trials_total=rec.spec.trials,
            best=best_trial(trials),
            trials=trials,
            error=rec.error,
            links=tune_links(tune_id),
        )

    async def list_tunes(self) -> TunesPage:
        views = [await self.get_tune(t) for t in await asyncio.to_thread(self.store.tune_ids)]
        return TunesPage(data=views, count=len(views))

    async def best_scenario(self, tune_id: str) -> Scenario:
        """The best feasible gains so far as a preset-like Scenario (NotFound without one)."""
        view = await self.get_tune(tune_id)
        rec = await asyncio.to_thread(self.store.tune, tune_id)
        if rec is None or view.best is None or view.best.objective is None:
            raise NotFound(
                f"tune {tune_id} has no feasible trial yet ({view.trials_done} of {view.trials_total} "
                f"done, status {view.status})"
            )
        return best_scenario(rec.spec, view.best.params, view.best.objective)
