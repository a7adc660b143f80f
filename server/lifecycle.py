"""The lifecycle of live runs: creation, controls, workers' messages, endings.

Where and when a queued run starts is :mod:`server.placement`'s; the run record itself is
:class:`server.liverun.LiveRun`.

Threading: all state here (the runs, the queue, the slots' ``state`` and ``run_id``) is
read and written on the event loop only, so it needs no locks. The pool's reader threads
call just two things: ``on_message`` and ``on_exit`` through ``call_soon_threadsafe``, and
:meth:`Lifecycle.on_chunk`, which only hands rows to the storage writer thread and posts
the stored count back to the loop. Every SQLite write goes through that one writer
(:class:`server.storage.Writer`), in order; nothing here blocks the loop on SQLite.

A run stays in :attr:`Lifecycle.runs` from its creation until its end is stored: while it
is live, and for the moment between its end and the write of its final record, so a read
never sees an older state than one already announced.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import time
import uuid
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from server.admission import Admission
from server.broker import RunBroker
from server.costs import need
from server.exceptions import Conflict, InvalidInput, LimitExceeded
from server.liverun import LiveRun
from server.messages import (
    Applied,
    Chunk,
    ControlRun,
    Ended,
    Frames,
    FromWorker,
    Load,
    Ready,
    Rejected,
    StopRun,
)
from server.model import (
    ControlKind,
    EndCause,
    EventView,
    RunOptions,
    RunStatus,
    RunView,
)
from server.placement import Placement
from server.pool import WorkerPool, WorkerSlot, post
from server.protocol import StatusPayload, event_message, frames_message, status_message
from server.quotas import CreationRate, owner_of
from server.settings import Settings
from server.storage import Storage, Writer, expected_bytes, row_bytes
from server.supervisor import Supervisor, exit_sentence
from sim_core.jsonsafe import json_safe
from sim_core.scenario import Scenario

log = logging.getLogger("auv_ppc.runs")


class Lifecycle:
    def __init__(
        self, settings: Settings, storage: Storage, writer: Writer, broker: RunBroker, admission: Admission
    ):
        self.settings = settings
        self.storage = storage
        self.writer = writer
        self.broker = broker
        self.admission = admission
        self.pool = WorkerPool(
            settings.workers,
            warmup=settings.warmup,
            nice=settings.worker_nice,
            on_message=self.on_message,
            on_exit=self._on_exit,
            on_chunk=self.on_chunk,
        )
        self.supervisor = Supervisor(self.pool, on_death=self._worker_died)
        self.runs: dict[str, LiveRun] = {}
        self.groups: dict[str, list[str]] = {}  # the groups of the runs in self.runs
        self.placement = Placement(
            settings, self.pool, self.runs, broker, lambda: self.loop, lambda: self.stopping, self._started
        )
        self.creation_rate = CreationRate(settings.max_creations_per_minute, settings.creation_burst)
        self._cids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self.stopping = False

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        assert self._loop is not None, "the lifecycle has not been started"
        return self._loop

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.supervisor.start(loop)

    @property
    def queue(self) -> deque[LiveRun]:
        """The queued runs, in order."""
        return self.placement.queue

    def live(self, run_id: str) -> LiveRun | None:
        """The run if it is live (queued, running or paused)."""
        run = self.runs.get(run_id)
        return run if run is not None and run.status.live else None

    # --- views ------------------------------------------------------------------------------

    def view(self, run: LiveRun) -> RunView:
        members = list(self.groups.get(run.group, ())) if run.group else []
        return run.view(members, self.broker.clients(run.id))

    # --- commands ---------------------------------------------------------------------------

    def client_live(self, client: str) -> int:
        """Queued, running and paused runs of one client."""
        return sum(1 for r in self.runs.values() if r.client == client and r.status.live)

    def check_client(self, client: str, wanted: int) -> None:
        """LimitExceeded (429) if ``client`` may not start ``wanted`` more runs now: its live
        runs and its creation rate. These need no scenario, so the run routes ask them first
        and a client past its limits costs a lookup, not a preset's validation."""
        self.admission.client_runs(client, wanted, self.client_live(client))
        self.creation_rate.check(client, wanted)

    def storage_need(self, scenarios: list[Scenario]) -> tuple[int, int]:
        """Bytes the runs of ``scenarios`` will store, and bytes the live runs have still to."""
        needed = sum(expected_bytes(int(round(sc.duration * sc.record_rate)) + 1) for sc in scenarios)
        reserved = sum(
            max(0, r.expected_rows - r.rows) * row_bytes() for r in self.runs.values() if r.status.live
        )
        return needed, reserved

    def create(
        self,
        scenarios: list[Scenario],
        options: RunOptions,
        group: str | None,
        client: str | None = None,
        control_hash: str | None = None,
    ) -> list[LiveRun]:
        """Queue several runs at once: all are accepted or none (429, 507).

        ``client`` is the quota key of who asks (None for an in-process caller, which only
        the server-wide limits apply to); ``control_hash`` the hash of the token that
        controls them (:mod:`server.tokens`), one for all of them."""
        if self.stopping:
            raise LimitExceeded("the server is shutting down")
        speed, rate = self.admission.options(options)
        for sc in scenarios:
            self.admission.scenario(sc)
        placement = self.placement
        loads = placement.slot_loads()
        wanted = [need(speed, placement.costs.estimate(sc)) for sc in scenarios]
        self.admission.capacity(
            len(scenarios),
            startable=placement.startable(wanted, loads),
            queued=len(self.queue),
            running=sum(1 for r in self.runs.values() if r.slot is not None and r.status.live),
            committed=sum(x.committed for x in loads),
        )
        if client is not None:
            self.check_client(client, len(scenarios))
        needed, reserved = self.storage_need(scenarios)
        self.admission.storage(needed, self.storage.used_bytes, reserved)
        if client is not None:
            self.creation_rate.take(client, len(scenarios))
        runs = []
        for sc in scenarios:
            run = LiveRun(
                id=uuid.uuid4().hex[:16],
                scenario=sc,
                scenario_json=sc.model_dump_json(),
                scenario_dict=sc.model_dump(mode="json"),
                created=time.time(),
                speed=speed,
                admitted_speed=speed,
                frame_rate=rate,
                group=group,
                paused=options.paused,
                gains=sc.controller.gains,
                client=client,
                control_hash=control_hash,
            )
            self._write(
                self.storage.insert_run,
                run.id,
                created=run.created,
                status=str(RunStatus.QUEUED),
                scenario_json=run.scenario_json,
                options={"speed": speed, "frame_rate": rate},
                group=group,
                control_hash=control_hash,
                owner=owner_of(client),
            )
            self.runs[run.id] = run
            if group is not None:
                self.groups.setdefault(group, []).append(run.id)
            self.broker.open(run.id)
            self.queue.append(run)
            if run.paused:  # its pause counts from now, queued or not
                run.pause_timer = self.loop.call_later(
                    self.settings.pause_timeout_s, self._pause_expired, run
                )
            runs.append(run)
        placement.dispatch()
        return runs

    def cancel(self, run: LiveRun, cause: EndCause = EndCause.CANCELLED, reason: str | None = None) -> None:
        """Stop a live run now (status ``cancelled``, what was recorded is kept)."""
        if run.ending:
            return  # its worker has ended it; the end is told once its rows are stored
        if run.slot is None:
            self.finalize(run, RunStatus.CANCELLED, cause, reason or "cancelled before it started.")
            return
        slot = run.slot
        self.pool.send(slot, StopRun(run.id, "cancel"))
        gen = slot.gen
        self.finalize(run, RunStatus.CANCELLED, cause, reason or f"cancelled at t = {run.t:.2f} s.")
        # the worker confirms at its next chunk boundary, within a chunk's budget
        grace = self.settings.cancel_grace_s + self.settings.chunk_budget_s
        self.loop.call_later(grace, self._kill_if_still_hosting, slot, gen, run.id)

    def _pause_expired(self, run: LiveRun) -> None:
        run.pause_timer = None
        # not if a resume is on its way; a run created paused counts from its creation, in
        # the queue too (else one that waited there for a worker held it for twice the limit)
        if run.paused and run.status in (RunStatus.PAUSED, RunStatus.QUEUED):
            limit = self.settings.pause_timeout_s
            when = f"at t = {run.t:.2f} s" if run.slot is not None else "before it started"
            self.cancel(
                run,
                EndCause.PAUSED_TIMEOUT,
                f"cancelled {when}: it had been paused for {limit:g} s, the longest this server "
                "keeps a paused run (pause_timeout_s).",
            )

    def _kill_if_still_hosting(self, slot: WorkerSlot, gen: int, run_id: str) -> None:
        if slot.gen == gen and run_id in slot.run_ids:
            log.warning("worker %d did not stop cancelled run %s in time", slot.index, run_id)
            self.pool.kill(slot)

    async def control(
        self, run: LiveRun, kind: ControlKind, payload: Any, timeout: float | None
    ) -> tuple[bool, dict[str, Any] | None]:
        """Send a control; wait up to ``timeout`` for the worker to apply it."""
        if run.slot is None:
            raise Conflict(f"run {run.id} is queued; controls apply once it is running")
        self.admission.event_room(run.id, len(run.events), len(run.acks))
        if kind is ControlKind.PAUSE:
            if run.paused:
                raise Conflict(f"run {run.id} is already paused")
            run.paused = True
        elif kind is ControlKind.RESUME:
            if not run.paused:
                raise Conflict(f"run {run.id} is not paused")
            run.paused = False
        elif kind is ControlKind.SPEED:
            run.speed = payload = self.admission.speed(payload)
        elif kind is ControlKind.SET_GAINS:
            run.gains, payload = self.admission.gains(run.gains, payload)
        cid = next(self._cids)
        fut: asyncio.Future[dict[str, Any]] = self.loop.create_future()
        run.acks[cid] = fut
        if not self.pool.send(run.slot, ControlRun(run.id, cid, kind.value, payload)):
            run.acks.pop(cid, None)
            raise Conflict(f"run {run.id} is ending (its worker is gone)")
        timeout = self.settings.control_timeout_s if timeout is None else timeout
        try:
            event = await asyncio.wait_for(asyncio.shield(fut), timeout)
        except TimeoutError:
            return False, None
        return True, event

    def _started(self, run: LiveRun) -> None:
        run.started = time.time()
        self._set_status(run, RunStatus.PAUSED if run.paused else RunStatus.RUNNING, started=run.started)

    def _set_status(self, run: LiveRun, status: RunStatus, **extra: Any) -> None:
        run.status = status
        if status is RunStatus.PAUSED:  # it holds a worker: not forever
            if run.pause_timer is None:
                run.pause_timer = self.loop.call_later(
                    self.settings.pause_timeout_s, self._pause_expired, run
                )
        elif run.pause_timer is not None:
            run.pause_timer.cancel()
            run.pause_timer = None
        self._write(self.storage.update_run, run.id, status=str(status), **extra)
        self.broker.publish(run.id, status_message(run.id, StatusPayload(status=status, t=run.t)))

    # --- messages from workers --------------------------------------------------------------

    def on_chunk(self, msg: Chunk) -> None:
        """From a reader thread: queue the rows for the writer; the count reaches the loop."""
        fut = self.writer.submit(self.storage.append_rows, msg.run_id, msg.row_start, msg.rows, msg.t_sim)
        stored = msg.row_start + len(msg.rows)

        def done(f: Future[bool]) -> None:  # on the writer thread
            if not f.cancelled() and f.exception() is None and f.result():
                self._post(self._rows_stored, msg.run_id, stored)

        fut.add_done_callback(done)

    def _rows_stored(self, run_id: str, rows: int) -> None:
        run = self.runs.get(run_id)
        if run is not None:
            run.rows = max(run.rows, rows)

    def on_message(self, slot: WorkerSlot, gen: int, msg: FromWorker) -> None:
        """On the loop: one message of a worker (``gen`` tells a replaced worker's apart)."""
        if gen != slot.gen:
            return
        try:
            if isinstance(msg, Ready):
                self.supervisor.ready(slot, msg.warmup_s, msg.inherited)
                self.placement.dispatch()
                return
            if isinstance(msg, Ended):
                self._on_end(slot, msg)
                return
            if isinstance(msg, Load):
                self._on_load(slot, msg)
                return
            run = self.live(msg.run_id) if not isinstance(msg, Chunk) else None
            if run is None or run.slot is not slot:
                return  # a run that was cancelled or already failed
            if isinstance(msg, Frames):
                run.t = msg.t_sim
                self.broker.publish(
                    run.id,
                    frames_message(run.id, msg.rows, produced=msg.produced, t_sim=msg.t_sim, busy=msg.busy),
                )
            elif isinstance(msg, Applied):
                self._on_applied(run, msg)
            elif isinstance(msg, Rejected):
                fut = run.acks.pop(msg.control_id, None)
                if fut is not None and not fut.done():
                    fut.set_exception(InvalidInput([((), line) for line in msg.errors]))
        except Exception:  # never let one message take the loop's callback down silently
            log.exception("handling %s from worker %d", type(msg).__name__, slot.index)

    def _on_applied(self, run: LiveRun, msg: Applied) -> None:
        event = msg.event
        run.events.append(event)
        self._write(self.storage.update_run, run.id, events=list(run.events))
        self.broker.publish(run.id, event_message(run.id, EventView.model_validate(event)))
        if event["type"] == "pause":
            self._set_status(run, RunStatus.PAUSED)
        elif event["type"] == "resume":
            self._set_status(run, RunStatus.RUNNING)
        fut = run.acks.pop(msg.control_id, None)
        if fut is not None and not fut.done():
            fut.set_result(event)

    def _on_load(self, slot: WorkerSlot, msg: Load) -> None:
        now = time.monotonic()
        # the CPU it used over the last half second or more (a report right after a run's
        # first chunk comes milliseconds after the one before: too short to divide by)
        if slot.cpu_marks is None:
            slot.cpu_marks = ((now, msg.cpu_s), (now, msg.cpu_s))
        elif now - slot.cpu_marks[1][0] >= 0.4:
            slot.cpu_marks = (slot.cpu_marks[1], (now, msg.cpu_s))
        for run_id, cost in msg.costs.items():
            run = self.live(run_id)
            if run is not None and run.slot is slot and cost > 0:
                run.cost = cost
                self.placement.costs.learn(run.scenario, cost)
        if self.queue:
            self.placement.dispatch()

    def _on_end(self, slot: WorkerSlot, msg: Ended) -> None:
        slot.run_ids.discard(msg.run_id)
        if not slot.run_ids and slot.state == "busy":
            slot.state = "idle"
        run = self.live(msg.run_id)
        if run is not None:
            run.t = msg.t_end
            run.ending = True
            # every chunk it sent came before this message and is queued for the writer: the
            # end is told once they are stored, so that an ended run shows all its rows
            barrier = self.writer.submit(lambda: None)
            barrier.add_done_callback(lambda _: self._post(self._end_told, run, msg))
        self.placement.dispatch()

    def _end_told(self, run: LiveRun, msg: Ended) -> None:
        if msg.status == "stopped":
            self.finalize(run, RunStatus.INTERRUPTED, EndCause.INTERRUPTED, self.interrupted_reason(run))
        else:
            self.finalize(run, RunStatus(msg.status), msg.end_cause, msg.reason, msg.metrics)

    def _on_exit(self, slot: WorkerSlot, gen: int, exitcode: int | None) -> None:
        self.supervisor.exited(slot, gen, exitcode)

    def _worker_died(self, run_id: str, exitcode: int | None) -> None:
        run = self.live(run_id)
        if run is not None and not run.ending:
            self.finalize(
                run,
                RunStatus.FAILED,
                EndCause.WORKER_DIED,
                (
                    f"the worker process running this run died ({exit_sentence(exitcode)}) at "
                    f"t = {run.t:.2f} s; what was recorded until then is kept."
                ),
            )

    # --- endings --------------------------------------------------------------------------

    @staticmethod
    def interrupted_reason(run: LiveRun) -> str:
        return f"the server stopped at t = {run.t:.2f} s of this run; what was recorded until then is kept."

    def finalize(
        self,
        run: LiveRun,
        status: RunStatus,
        cause: EndCause | None,
        reason: str | None,
        metrics: dict[str, Any] | None = None,
    ) -> None:
        """The run's end: announced now, kept in memory until its record is stored."""
        if not run.status.live:
            return
        try:
            self.queue.remove(run)
        except ValueError:
            pass
        run.status, run.end_cause, run.reason = status, cause, reason
        if run.pause_timer is not None:
            run.pause_timer.cancel()
            run.pause_timer = None
        run.metrics = json_safe(metrics) if metrics else None
        run.finished = time.time()
        run.end_stored = self._write(
            self.storage.update_run,
            run.id,
            status=str(status),
            end_cause=None if cause is None else str(cause),
            reason=reason,
            finished=run.finished,
            metrics=run.metrics,
            events=list(run.events),
            t_end=run.t,
        )
        run.end_stored.add_done_callback(lambda _: self._post(self._forget, run))
        self.broker.publish(
            run.id,
            status_message(
                run.id,
                StatusPayload(
                    status=status, end_cause=cause, reason=reason, t=run.t, metrics=run.metrics, final=True
                ),
            ),
        )
        self.broker.close(run.id)
        for ack in run.acks.values():
            if not ack.done():
                ack.set_exception(Conflict(f"run {run.id} ended ({status})"))
                ack.exception()  # retrieved: no "never retrieved" warning if nobody waits
        run.acks.clear()
        run.ended.set()
        log.info("run %s %s%s", run.id, status, f": {reason}" if reason else "")

    def _forget(self, run: LiveRun) -> None:
        """Its final record is stored (or the write failed, and was logged): reads go there."""
        if self.runs.get(run.id) is run:
            del self.runs[run.id]
        if run.group is not None and not any(self.runs.get(i) for i in self.groups.get(run.group, ())):
            self.groups.pop(run.group, None)

    async def shutdown(self) -> None:
        """Save what the live runs have, mark them interrupted, stop the workers."""
        self.stopping = True
        for run in list(self.queue):
            self.finalize(
                run,
                RunStatus.INTERRUPTED,
                EndCause.INTERRUPTED,
                "the server stopped before this run started.",
            )
        live = [r for r in self.runs.values() if r.status.live]
        for run in live:
            if run.slot is not None:
                self.pool.send(run.slot, StopRun(run.id, "shutdown"))
        if live:
            waits = [asyncio.create_task(r.ended.wait()) for r in live]
            await asyncio.wait(waits, timeout=self.settings.shutdown_grace_s)
            for w in waits:
                w.cancel()
        for run in [r for r in self.runs.values() if r.status.live]:
            self.finalize(run, RunStatus.INTERRUPTED, EndCause.INTERRUPTED, self.interrupted_reason(run))
        await self.supervisor.stop(timeout=2.0)

    # --- plumbing ---------------------------------------------------------------------------

    def _write(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Future[Any]:
        """Queue a storage write (it runs on the writer thread, in order)."""
        return self.writer.submit(fn, *args, **kwargs)

    def _post(self, fn: Callable[..., None], *args: Any) -> None:
        post(self._loop, fn, *args)
