"""The run service: the one typed API that REST, the websocket and the dashboard use.

Every method takes and returns the models of :mod:`server.model`::

    service = RunService(settings)
    await service.start()
    health = await service.wait_ready()     # -> HealthView once every worker is warm (optional)
    run = await service.create(scenario, RunOptions(speed=2))       # -> CreatedRun (a RunView)
    sub = await service.subscribe(run.id)                           # hello, history, live
    await service.authorize(run.id, run.control_token)              # Forbidden without it
    result = await service.control(run.id, ControlKind.SET_GAINS, {"K2": 500})
    await service.cancel(run.id)                                    # -> RunView
    pair = await service.create_group([sc_ppc, sc_com])             # one group, all or none
    await service.stop()

It composes the parts, each in its own module: admission and limits
(:mod:`server.admission`, per-client quotas in :mod:`server.quotas`), the live runs'
lifecycle (:mod:`server.lifecycle`), worker respawn (:mod:`server.supervisor`), ended runs
read back and replayed (:mod:`server.replay`), exports (:mod:`server.export`), storage and
its one writer thread (:mod:`server.storage`), the fan-out to subscribers
(:mod:`server.broker`). Call it from the event loop it was started
on; reads of stored runs run in threads, writes on the writer thread.

Capabilities: ``create`` returns the run's control token once (``CreatedRun``), and keeps
only its hash. The commands (``control``, ``cancel``, ``delete``, ``rename``) trust their
caller: a front that acts for someone else (REST, the websocket, the dashboard) asks
:meth:`authorize` first, with the token that someone presented.
"""

from __future__ import annotations

import asyncio
import logging
import shutil
import sqlite3
import time
import uuid
from typing import Any, Literal

import numpy as np

from server import __version__
from server.admission import Admission
from server.broker import RunBroker, Subscription
from server.exceptions import Conflict, Forbidden, InvalidInput, NotFound
from server.export import Export, csv_stream, json_stream
from server.lifecycle import Lifecycle
from server.model import (
    ControlKind,
    ControlResult,
    CreatedRun,
    EventView,
    HealthView,
    LoadView,
    RunOptions,
    RunPage,
    RunsCount,
    RunStatus,
    RunView,
    StorageView,
    WorkersView,
    clean_label,
)
from server.protocol import PROTOCOL_VERSION, hello_message
from server.quotas import Slots, owner_of
from server.replay import read_thinned, replay, stored_view
from server.settings import Settings
from server.storage import Storage, Writer, damage_sentence, is_damage
from server.tokens import RUN_TOKEN_HEADER, RUN_TOKEN_PARAM, matches, new_token, token_hash
from sim_core.presets import csv_metadata
from sim_core.scenario import Scenario

log = logging.getLogger("auv_ppc.runs")

INTERRUPTED_AT_START = "the server stopped while this run was live; what was recorded until then is kept."


class RunService:
    def __init__(self, settings: Settings):
        self.settings = settings
        self.storage = Storage(settings.database_path)
        self.writer = Writer(self.storage)
        self.broker = RunBroker(
            queue_size=settings.ws_queue_messages,
            keep_rows=settings.ws_conflated_rows,
            drop_after_s=settings.ws_drop_after_s,
            history_rows=settings.history_rows,
            history_message_rows=settings.history_message_rows,
        )
        self.admission = Admission(settings)
        self.lifecycle = Lifecycle(settings, self.storage, self.writer, self.broker, self.admission)
        self.pool = self.lifecycle.pool
        self.started_at = time.time()
        #: set once a read finds the database file damaged: health says so from then on
        self.storage_problem: str | None = None
        self.export_slots = Slots(settings.max_concurrent_exports, "max_concurrent_exports", "exports")
        self._replays: set[asyncio.Task[None]] = set()

    # --- start and stop -------------------------------------------------------------------

    async def start(self) -> None:
        await asyncio.to_thread(self.storage.open)
        self.writer.start()
        swept = await asyncio.wrap_future(
            self.writer.submit(self.storage.mark_interrupted, INTERRUPTED_AT_START)
        )
        if swept:
            log.warning("marked %d run(s) left live by the last server as interrupted", len(swept))
        self.lifecycle.start(asyncio.get_running_loop())

    async def stop(self) -> None:
        """Save what the live runs have, mark them interrupted, stop the workers, write out."""
        for task in list(self._replays):
            task.cancel()
        await self.lifecycle.shutdown()
        await asyncio.to_thread(self.writer.close)
        await asyncio.to_thread(self.storage.close)

    # --- queries ----------------------------------------------------------------------------

    def health(self) -> HealthView:
        """``status`` is ``starting`` until every worker is first ready, then ``ok`` while
        they all are, ``degraded`` while one is being replaced."""
        slots = self.pool.slots
        supervisor = self.lifecycle.supervisor
        alive = sum(1 for s in slots if s.alive)
        ready = sum(1 for s in slots if s.ready)
        busy = sum(1 for s in slots if s.run_ids)
        active = sum(
            1 for r in self.lifecycle.runs.values() if r.status in (RunStatus.RUNNING, RunStatus.PAUSED)
        )
        all_ready = ready == len(slots)
        if self.storage_problem is not None:
            status: Literal["starting", "ok", "degraded", "damaged"] = "damaged"
        elif not supervisor.all_ready.is_set():
            status = "starting"
        else:
            status = "ok" if all_ready else "degraded"
        return HealthView(
            status=status,
            ready=all_ready,
            version=__version__,
            protocol=PROTOCOL_VERSION,
            workers=WorkersView(
                size=len(slots), alive=alive, ready=ready, busy=busy, ready_after_s=supervisor.ready_after_s
            ),
            load=self.load_view(),
            runs=RunsCount(active=active, queued=len(self.lifecycle.queue)),
            storage_problem=self.storage_problem,
            storage=self.storage_view(),
        )

    def load_view(self) -> LoadView:
        """The CPU the live runs commit against what the workers may give them."""
        slots = self.pool.slots
        shares = [x for x in (s.cpu_share for s in slots if s.alive) if x is not None]
        return LoadView(
            committed=round(sum(x.committed for x in self.lifecycle.placement.slot_loads()), 4),
            limit=len(slots) * self.settings.worker_load_limit,
            used=round(sum(shares), 4) if shares else None,
            hosted=sum(len(s.run_ids) for s in slots),
            per_worker=self.settings.max_runs_per_worker,
        )

    def storage_view(self) -> StorageView:
        """The database's size on disk, its pages in use against the quota, the disk's free
        space (file sizes and one statvfs: no SQLite on the loop)."""
        database, wal = self.storage.disk_bytes()
        try:
            free: int | None = shutil.disk_usage(self.settings.data_dir).free
        except OSError:
            free = None
        return StorageView(
            database_bytes=database,
            wal_bytes=wal,
            used_bytes=self.storage.used_bytes,
            study_bytes=self.admission.study_bytes(),
            quota_bytes=self.admission.quota_bytes,
            policy=self.settings.storage_policy,
            free_bytes=free,
        )

    def storage_failed(self, exc: sqlite3.Error) -> tuple[str, bool]:
        """What to tell a client whose request met a storage error, and whether it may pass
        (try again) or will not (the file is damaged: health says so from now on)."""
        if is_damage(exc):
            self.storage_problem = damage_sentence(self.storage.path, str(exc))
            return self.storage_problem, False
        return f"the run database is unavailable ({exc}); try again later", True

    async def wait_ready(self) -> HealthView:
        """Wait until every worker is first ready (at once if they have been); the health then."""
        await self.lifecycle.supervisor.all_ready.wait()
        return self.health()

    def is_live(self, run_id: str) -> bool:
        return self.lifecycle.live(run_id) is not None

    def worker_pid(self, run_id: str) -> int | None:
        """The pid of the worker process running a live run (None if queued or ended)."""
        run = self.lifecycle.live(run_id)
        return run.slot.pid if run is not None and run.slot is not None else None

    async def get(self, run_id: str) -> RunView:
        run = self.lifecycle.runs.get(run_id)
        if run is not None:
            return self.lifecycle.view(run)
        record = await asyncio.to_thread(self._read_record, run_id)
        if record is None:
            raise NotFound(f"no run with id {run_id!r}")
        return self._newest(record)

    def _read_record(self, run_id: str) -> tuple[dict[str, Any], list[str]] | None:
        record = self.storage.get_run(run_id)
        if record is None:
            return None
        return record, self.storage.group_members(record["group"]) if record["group"] else []

    def _newest(self, stored: tuple[dict[str, Any], list[str]]) -> RunView:
        record, members = stored
        run = self.lifecycle.runs.get(record["id"])
        if run is not None:  # it changed state since it was read: the memory is newer
            return self.lifecycle.view(run)
        return stored_view(record, members)

    async def group(self, group: str) -> list[RunView]:
        """The runs of a group, in the order they were started."""
        ids = list(self.lifecycle.groups.get(group, ()))
        if not ids:
            ids = await asyncio.to_thread(self.storage.group_members, group)
        return [await self.get(i) for i in ids]

    async def list_runs(self, offset: int = 0, limit: int = 50) -> RunPage:
        """Stored runs, newest first. The page's views are built on a thread: a page of
        hundreds of runs is tens of milliseconds of pydantic, which the loop (health,
        controls, frames) must not wait behind; only the runs still in memory are built here."""

        def read() -> tuple[list[tuple[dict[str, Any], list[str]]], list[RunView], int]:
            records, count = self.storage.list_runs(offset, limit)
            members = self.storage.groups_members(sorted({r["group"] for r in records if r["group"]}))
            stored = [(r, members.get(r["group"], [])) for r in records]
            return stored, [stored_view(r, m) for r, m in stored], count

        in_memory = set(self.lifecycle.runs)
        records, views, count = await asyncio.to_thread(read)
        for i, (record, _) in enumerate(records):
            if record["id"] in in_memory and record["id"] not in self.lifecycle.runs:
                # it ended while the page was read: the read may predate its final record,
                # and the memory has let it go since, so its stored record is final now
                final = await asyncio.to_thread(self._read_record, record["id"])
                if final is not None:
                    records[i] = final
                    views[i] = stored_view(*final)
            run = self.lifecycle.runs.get(record["id"])
            if run is not None:  # it changed state since it was read: the memory is newer
                views[i] = self.lifecycle.view(run)
        return RunPage(data=views, count=count, offset=offset, limit=limit)

    async def series(self, run_id: str, keep: int | None = None) -> tuple[RunView, np.ndarray]:
        """A run's view and its recorded rows, (n, len(COLUMNS)) float64: all of them (memory
        grows with the run, ~160 B a row), or at most ``keep`` evenly spaced (read a range
        at a time, memory for ``keep`` rows)."""
        view = await self.get(run_id)
        record_rate = float(view.scenario["record_rate"])
        if keep is None:
            rows = await asyncio.to_thread(self.storage.read_series, run_id, record_rate)
        else:
            rows = await asyncio.to_thread(
                read_thinned, self.storage, run_id, record_rate, keep, self.settings.read_chunk_rows
            )
        return view, rows

    async def export(self, run_id: str, fmt: Literal["csv", "json"]) -> Export:
        """A run's series as CSV or columnar JSON, streamed from storage a range at a time.

        Takes one of ``max_concurrent_exports`` slots (429 if none is free) until the
        export is closed; iterate it, then close it (an ``async with`` does).
        """
        view = await self.get(run_id)  # 404
        release = self.export_slots.acquire()
        try:
            n = await asyncio.to_thread(self.storage.series_length, run_id)
        except BaseException:
            release()
            raise
        raw_rate = view.scenario["record_rate"]
        rate = float(raw_rate)
        chunk = self.settings.read_chunk_rows
        storage = self.storage
        if fmt == "csv":
            meta = csv_metadata(
                Scenario.from_record(view.scenario), [e.model_dump(mode="json") for e in view.events]
            )
            pieces = csv_stream(lambda a, b: storage.read_rows(run_id, rate, a, b), n, chunk, meta)
            return Export(pieces, release, "text/csv", f"{run_id}.csv")
        # a column is 1/len(COLUMNS) of a row: longer ranges, pieces of about the CSV's size
        pieces = json_stream(
            run_id, raw_rate, lambda j, a, b: storage.read_column(run_id, j, rate, a, b), n, chunk * 8
        )
        return Export(pieces, release, "application/json", f"{run_id}.json")

    # --- commands ---------------------------------------------------------------------------

    def check_client(self, client: str, wanted: int) -> None:
        """The per-client limits (live runs, creation rate) alone: 429 before a request's
        scenario is built (:meth:`Lifecycle.check_client`); :meth:`create` checks them again."""
        self.lifecycle.check_client(client, wanted)

    async def create(
        self, scenario: Scenario, options: RunOptions | None = None, client: str | None = None
    ) -> CreatedRun:
        """Queue a run; its view with its control token (given only here). ``client`` is
        the quota key of who asks (:func:`server.quotas.client_key`); None (in-process)
        skips the per-client quotas."""
        await self._make_room([scenario])
        token = new_token()
        (run,) = self.lifecycle.create([scenario], options or RunOptions(), None, client, token_hash(token))
        return CreatedRun(**dict(self.lifecycle.view(run)), control_token=token)

    async def create_group(
        self, scenarios: list[Scenario], options: RunOptions | None = None, client: str | None = None
    ) -> list[CreatedRun]:
        """Several runs started together as one group (a compare pair): all or none (429).
        Each member counts in the client's quotas; one control token controls them all."""
        await self._make_room(scenarios)
        group = uuid.uuid4().hex[:16]
        token = new_token()
        runs = self.lifecycle.create(scenarios, options or RunOptions(), group, client, token_hash(token))
        return [CreatedRun(**dict(self.lifecycle.view(r)), control_token=token) for r in runs]

    async def authorize(
        self, run_id: str, token: str | None, *, admin: bool = False, client: str | None = None
    ) -> None:
        """Allow a control (pause, resume, gains, speed, cancel, delete) of a run: with its
        control token, or ``admin`` (the caller presented the server's token), or as the user
        who started it (``client`` is the caller's quota key, ``user:NAME`` for a user:
        :mod:`server.users`). NotFound for no such run, else Forbidden (403) naming what is
        needed; watching needs none of them."""
        run = self.lifecycle.runs.get(run_id)
        if run is not None:
            stored, digest, owner = True, run.control_hash, owner_of(run.client)
        else:
            stored, digest, owner = await asyncio.to_thread(self.storage.control, run_id)
        if not stored:
            raise NotFound(f"no run with id {run_id!r}")
        if admin or matches(token, digest):
            return
        if owner is not None and owner == owner_of(client):
            return
        if token is not None:
            raise Forbidden(f"run {run_id}: the control token sent is not this run's")
        user = owner_of(client)
        if user is not None:
            raise Forbidden(
                f"run {run_id} was not started by user {user}: controls need its control_token "
                f"(header {RUN_TOKEN_HEADER}, or ?{RUN_TOKEN_PARAM}= on its websocket) or the admin's token"
            )
        if digest is None:
            raise Forbidden(
                f"run {run_id} was stored before runs had control tokens: only the server's token "
                "(Authorization: Bearer) may control or delete it"
            )
        raise Forbidden(
            f"run {run_id}: controls need its control_token (header {RUN_TOKEN_HEADER}, or "
            f"?{RUN_TOKEN_PARAM}= on its websocket) or the server's token; without one a "
            "client may watch and export it only"
        )

    async def _make_room(self, scenarios: list[Scenario]) -> None:
        """Under storage_policy ``retire``: delete the oldest ended runs until the new ones
        fit in the quota (the quota check itself is the lifecycle's, after this)."""
        if self.settings.storage_policy != "retire":
            return
        needed, reserved = self.lifecycle.storage_need(scenarios)
        room = self.admission.quota_bytes - self.admission.study_bytes() - reserved - needed
        if 0 <= room < self.storage.used_bytes:  # (room < 0: it cannot fit at all; refused)
            keep = set(self.lifecycle.runs)
            await asyncio.wrap_future(self.writer.submit(self.storage.retire_oldest, room, keep))

    async def cancel(self, run_id: str) -> RunView:
        """Stop a live run now (status ``cancelled``, what was recorded is kept)."""
        run = self.lifecycle.live(run_id)
        if run is None:
            view = await self.get(run_id)  # 404 if unknown
            raise Conflict(f"run {run_id} has already ended ({view.status})")
        self.lifecycle.cancel(run)
        return self.lifecycle.view(run)

    async def delete(self, run_id: str) -> None:
        """Delete a run that has ended, with its recorded series."""
        if self.lifecycle.live(run_id) is not None:
            raise Conflict(f"run {run_id} is live: cancel it first (DELETE cancels a live run)")
        ending = self.lifecycle.runs.get(run_id)
        if ending is not None and ending.end_stored is not None:  # ended a moment ago
            await asyncio.wrap_future(ending.end_stored)
        if not await asyncio.wrap_future(self.writer.submit(self.storage.delete_run, run_id)):
            raise NotFound(f"no run with id {run_id!r}")

    async def rename(self, run_id: str, label: str) -> RunView:
        """Give a run (live or ended) a label of its own, tidied by :func:`clean_label`; one
        with no words clears it. InvalidInput for a label too long, NotFound for no such
        run. Stored at once: it outlives the server."""
        try:
            cleaned = clean_label(label)
        except ValueError as exc:
            raise InvalidInput([(("label",), str(exc))]) from None
        # on the writer thread, after its record's insert: its end's update leaves the label be
        if not await asyncio.wrap_future(self.writer.submit(self.storage.set_label, run_id, cleaned)):
            raise NotFound(f"no run with id {run_id!r}")
        run = self.lifecycle.runs.get(run_id)
        if run is not None:  # the views made from memory show it too
            run.label = cleaned
        return await self.get(run_id)

    async def control(
        self, run_id: str, kind: ControlKind, payload: Any = None, timeout: float | None = None
    ) -> ControlResult:
        """Pause, resume, change speed or gains; wait up to ``timeout`` (default: the
        server's control_timeout_s) for the worker to apply it at its next step boundary.
        ``applied`` is False if it had not by then (it will)."""
        kind = ControlKind(kind)
        run = self.lifecycle.live(run_id)
        if run is None:
            view = await self.get(run_id)
            raise Conflict(f"run {run_id} has ended ({view.status}); it takes no controls")
        applied, event = await self.lifecycle.control(run, kind, payload, timeout)
        return ControlResult(
            run_id=run_id,
            status=run.status,
            applied=applied,
            event=EventView.model_validate(event) if event else None,
        )

    async def subscribe(self, run_id: str) -> Subscription:
        """Hello, the history so far (decimated), then live messages until the run ends.

        A run that has ended gets hello, its recorded series (decimated) and its final
        status, then the subscription ends.
        """
        run = self.lifecycle.live(run_id)
        if run is not None:
            self.admission.clients(run_id, self.broker.clients(run_id))
            return self.broker.subscribe(run_id, [hello_message(self.lifecycle.view(run))])
        ending = self.lifecycle.runs.get(run_id)
        if ending is not None and ending.end_stored is not None:  # ended a moment ago
            await asyncio.wrap_future(ending.end_stored)  # its last rows are stored before it
        view = await self.get(run_id)  # NotFound
        self.admission.clients(run_id, self.broker.clients(run_id))  # replays count too
        s = self.settings
        sub, task = replay(
            view,
            self.storage,
            self.broker,
            history_rows=s.history_rows,
            chunk_rows=s.read_chunk_rows,
            drop_after_s=s.ws_drop_after_s,
        )
        self._replays.add(task)
        task.add_done_callback(self._replays.discard)
        return sub
