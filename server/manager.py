"""The registry of runs: queueing, dispatch to workers, controls, endings, limits.

Everything here runs on the server's event loop (the pool's reader threads hand their
messages over with ``call_soon_threadsafe``), so the state needs no locks. The REST and
websocket layers are thin over this API, and the viser dashboard can use it in-process::

    run = await manager.create(scenario, RunOptions(speed=2))     # -> run view (dict)
    sub = await manager.subscribe(run["id"])                      # hello, history, live
    applied, event = await manager.control(run["id"], "set_gains", {"K2": 500})
    await manager.cancel(run["id"])
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import signal
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from server.broker import RunBroker, Subscription
from server.pool import WorkerPool, WorkerSlot
from server.protocol import PROTOCOL_VERSION, Message, clean, decimate, frames_message
from server.schemas import RunOptions
from server.settings import Settings
from server.storage import Storage
from sim_core.errors import describe
from sim_core.scenario import Gains, Scenario
from sim_core.simulate import COLUMNS

log = logging.getLogger("auv_ppc.runs")

INTERRUPTED_AT_START = ("the server stopped while this run was live; what was recorded until "
                        "then is kept.")


# --- errors (the REST layer maps them to status codes) ------------------------------------


class RunError(Exception):
    status_code = 400

    def __init__(self, detail: str):
        super().__init__(detail)
        self.detail = detail


class NotFound(RunError):
    status_code = 404


class Conflict(RunError):
    status_code = 409


class LimitExceeded(RunError):
    status_code = 429


class InvalidInput(RunError):
    """422: ``errors`` is a list of (loc, message) naming the field and its bound."""

    status_code = 422

    def __init__(self, errors: list[tuple[tuple, str]]):
        super().__init__("; ".join(f"{'.'.join(map(str, loc))}: {m}" for loc, m in errors))
        self.errors = errors


# --- a live run -----------------------------------------------------------------------------


@dataclass(eq=False)
class LiveRun:
    id: str
    scenario: Scenario
    scenario_json: str
    created: float
    speed: float | str
    frame_rate: float
    group: str | None
    paused: bool  # requested (the worker applies it at its next step boundary)
    gains: Gains
    status: str = "queued"
    started: float | None = None
    t: float = 0.0
    events: list[dict] = field(default_factory=list)
    slot: WorkerSlot | None = None
    acks: dict[int, asyncio.Future] = field(default_factory=dict)
    ended: asyncio.Event = field(default_factory=asyncio.Event)


def _exit_sentence(code: int | None) -> str:
    if code is None:
        return "its exit code is unknown"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name}"
    return f"exit code {code}"


class RunManager:
    def __init__(self, settings: Settings, storage: Storage | None = None,
                 broker: RunBroker | None = None):
        self.settings = settings
        self.storage = storage or Storage(settings.database_path)
        self.broker = broker or RunBroker(
            queue_size=settings.ws_queue_messages, keep_rows=settings.ws_conflated_rows,
            drop_after_s=settings.ws_drop_after_s, history_rows=settings.history_rows,
            history_message_rows=settings.history_message_rows)
        self.pool = WorkerPool(settings.workers, warmup=settings.warmup,
                               on_message=self._on_message, on_exit=self._on_exit,
                               on_chunk=self._on_chunk)
        self._live: dict[str, LiveRun] = {}
        self._queue: deque[LiveRun] = deque()
        self._rows: dict[str, int] = {}  # rows stored per live run (written by reader threads)
        self._cids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping = False
        self.started_at = time.time()

    # --- lifecycle ------------------------------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        await asyncio.to_thread(self.storage.open)
        swept = await asyncio.to_thread(self.storage.mark_interrupted, INTERRUPTED_AT_START)
        if swept:
            log.warning("marked %d run(s) left live by the last server as interrupted", len(swept))
        self.pool.start(self._loop)

    async def stop(self) -> None:
        """Save what the live runs have, mark them interrupted, stop the workers."""
        self._stopping = True
        for run in list(self._queue):
            self._finalize(run, "interrupted", "the server stopped before this run started.")
        live = list(self._live.values())
        for run in live:
            if run.slot is not None:
                self.pool.send(run.slot, ("control", run.id, 0, "stop", None))
        if live:
            waits = [asyncio.create_task(r.ended.wait()) for r in live]
            await asyncio.wait(waits, timeout=self.settings.shutdown_grace_s)
            for w in waits:
                w.cancel()
        for run in list(self._live.values()):
            self._finalize(run, "interrupted", self._interrupted_reason(run))
        await self.pool.stop(timeout=2.0)
        await asyncio.to_thread(self.storage.close)

    def _interrupted_reason(self, run: LiveRun) -> str:
        return (f"the server stopped at t = {run.t:.2f} s of this run; what was recorded until "
                "then is kept.")

    # --- queries ----------------------------------------------------------------------------

    def health(self) -> dict:
        slots = self.pool.slots
        alive = sum(1 for s in slots if s.alive)
        ready = sum(1 for s in slots if s.alive and s.state in ("idle", "busy", "draining"))
        busy = sum(1 for s in slots if s.state in ("busy", "draining"))
        active = sum(1 for r in self._live.values() if r.status in ("running", "paused"))
        return {"status": "ok" if alive == len(slots) else "degraded",
                "protocol": PROTOCOL_VERSION,
                "workers": {"size": len(slots), "alive": alive, "ready": ready, "busy": busy},
                "runs": {"active": active, "queued": len(self._queue)}}

    def live_ids(self) -> list[str]:
        return list(self._live)

    def worker_pid(self, run_id: str) -> int | None:
        """The pid of the worker process running a live run (None if queued or ended)."""
        run = self._live.get(run_id)
        return run.slot.pid if run is not None and run.slot is not None else None

    def _live_view(self, run: LiveRun) -> dict:
        return {
            "id": run.id, "created": run.created, "started": run.started, "finished": None,
            "status": run.status, "reason": None, "scenario": run.scenario.model_dump(mode="json"),
            "options": {"speed": run.speed, "frame_rate": run.frame_rate}, "group": run.group,
            "metrics": None, "events": list(run.events), "t_end": run.t,
            "rows": self._rows.get(run.id, 0), "paused": run.paused,
            "clients": self.broker.clients(run.id),
        }

    async def get(self, run_id: str) -> dict:
        run = self._live.get(run_id)
        if run is not None:
            return self._live_view(run)
        stored = await asyncio.to_thread(self.storage.get_run, run_id)
        if stored is None:
            raise NotFound(f"no run with id {run_id!r}")
        return self._stored_view(stored)

    def _stored_view(self, d: dict) -> dict:
        live = self._live.get(d["id"])
        if live is not None:  # it changed state since it was read: the live view is newer
            return self._live_view(live)
        d["paused"] = d["status"] == "paused"
        d["clients"] = 0
        return d

    async def list(self, offset: int, limit: int) -> tuple[list[dict], int]:
        rows, count = await asyncio.to_thread(self.storage.list_runs, offset, limit)
        return [self._stored_view(d) for d in rows], count

    async def series(self, run_id: str) -> tuple[dict, np.ndarray]:
        view = await self.get(run_id)
        rate = view["scenario"]["record_rate"]
        rows = await asyncio.to_thread(self.storage.read_series, run_id, rate)
        return view, rows

    # --- commands ---------------------------------------------------------------------------

    def check_options(self, options: RunOptions, loc: tuple = ("body",)) -> tuple[Any, float]:
        s = self.settings
        errors = []
        if options.speed != "max" and options.speed > s.max_speed:
            errors.append((loc + ("speed",), f"must be at most {s.max_speed:g} (the server's "
                                             "max_speed) or \"max\""))
        rate = options.frame_rate if options.frame_rate is not None else s.frame_rate
        if rate > s.max_frame_rate:
            errors.append((loc + ("frame_rate",), f"must be at most {s.max_frame_rate:g} Hz "
                                                  "(the server's max_frame_rate)"))
        if errors:
            raise InvalidInput(errors)
        return options.speed, rate

    def check_scenario(self, sc: Scenario, loc: tuple = ("body",)) -> None:
        rows = sc.duration * sc.record_rate
        if rows > self.settings.max_rows_per_run:
            raise InvalidInput([(loc + ("duration",), (
                f"duration x record_rate = {sc.duration:g} s x {sc.record_rate:g} Hz = {rows:.0f} "
                f"rows; this server records at most {self.settings.max_rows_per_run} rows per run "
                "(shorten the run or lower record_rate)"))])

    async def create(self, scenario: Scenario, options: RunOptions | None = None,
                     group: str | None = None) -> dict:
        (run,) = await self.create_many([scenario], options or RunOptions(), group)
        return self._live_view(run)

    async def create_many(self, scenarios: list[Scenario], options: RunOptions,
                          group: str | None = None) -> list[LiveRun]:
        """Start several runs at once: all are accepted or none (429)."""
        if self._stopping:
            raise LimitExceeded("the server is shutting down")
        speed, rate = self.check_options(options)
        for sc in scenarios:
            self.check_scenario(sc)
        idle = sum(1 for s in self.pool.slots if s.state == "idle")
        free = max(0, idle - len(self._queue)) + self.settings.max_queued_runs - len(self._queue)
        if len(scenarios) > free:
            raise LimitExceeded(
                f"the server is running {sum(1 for r in self._live.values() if r.slot)} run(s) "
                f"on {self.settings.workers} worker(s) and has {len(self._queue)} queued "
                f"(at most {self.settings.max_queued_runs}); try again when one ends")
        runs = []
        for sc in scenarios:
            run = LiveRun(id=uuid.uuid4().hex[:16], scenario=sc, scenario_json=sc.model_dump_json(),
                          created=time.time(), speed=speed, frame_rate=rate, group=group,
                          paused=options.paused, gains=sc.controller.gains)
            # synchronous on purpose: the capacity check above and the queueing stay atomic
            self.storage.insert_run(run.id, created=run.created, status="queued",
                                    scenario_json=run.scenario_json,
                                    options={"speed": speed, "frame_rate": rate}, group=group)
            self._live[run.id] = run
            self._rows[run.id] = 0
            self.broker.open(run.id)
            self._queue.append(run)
            runs.append(run)
        self._dispatch()
        return runs

    async def cancel(self, run_id: str) -> dict:
        """Stop a live run now (status ``cancelled``, what was recorded is kept)."""
        run = self._live.get(run_id)
        if run is None:
            view = await self.get(run_id)  # 404 if unknown
            raise Conflict(f"run {run_id} has already ended ({view['status']})")
        if run.slot is None:
            self._finalize(run, "cancelled", "cancelled before it started.")
        else:
            slot = run.slot
            self.pool.send(slot, ("control", run.id, 0, "cancel", None))
            slot.state = "draining"
            gen = slot.gen
            self._finalize(run, "cancelled", f"cancelled at t = {run.t:.2f} s.")
            self._loop.call_later(self.settings.cancel_grace_s, self._kill_if_draining,
                                  slot, gen, run.id)
        return await self.get(run_id)

    def _kill_if_draining(self, slot: WorkerSlot, gen: int, run_id: str) -> None:
        if slot.gen == gen and slot.state == "draining" and slot.run_id == run_id:
            log.warning("worker %d did not stop cancelled run %s in time", slot.index, run_id)
            self.pool.kill(slot)

    async def delete(self, run_id: str) -> None:
        if run_id in self._live:
            raise Conflict(f"run {run_id} is live: cancel it first (DELETE cancels a live run)")
        if not await asyncio.to_thread(self.storage.delete_run, run_id):
            raise NotFound(f"no run with id {run_id!r}")

    async def control(self, run_id: str, kind: str, payload: Any = None,
                      timeout: float | None = None) -> tuple[bool, dict | None]:
        """Send pause/resume/speed/set_gains; wait for the worker to apply it.

        Returns (applied, event): applied is False if the worker had not applied it within
        ``timeout`` (it will, at its next step boundary).
        """
        run = self._live.get(run_id)
        if run is None:
            view = await self.get(run_id)
            raise Conflict(f"run {run_id} has ended ({view['status']}); it takes no controls")
        if run.slot is None:
            raise Conflict(f"run {run_id} is queued; controls apply once it is running")
        if len(run.events) + len(run.acks) >= self.settings.max_events_per_run:
            raise LimitExceeded(f"run {run_id} has recorded {len(run.events)} controls, the "
                                f"most this server keeps per run")
        if kind == "pause":
            if run.paused:
                raise Conflict(f"run {run_id} is already paused")
            run.paused = True
        elif kind == "resume":
            if not run.paused:
                raise Conflict(f"run {run_id} is not paused")
            run.paused = False
        elif kind == "speed":
            try:
                options = RunOptions(speed=payload)
            except ValidationError as exc:
                raise InvalidInput([(("speed",), line) for line in describe(exc)]) from None
            speed, _ = self.check_options(options, loc=())
            run.speed = payload = speed
        elif kind == "set_gains":
            payload = {k: v for k, v in dict(payload).items() if v is not None}
            if not payload:
                raise InvalidInput([((), "give at least one gain to change")])
            try:
                new = Gains.model_validate({**run.gains.model_dump(), **payload})
            except ValidationError as exc:
                raise InvalidInput([((), line) for line in describe(exc)]) from None
            run.gains = new
            payload = {k: (list(v) if isinstance(v, tuple) else v) for k, v in payload.items()}
        else:
            raise InvalidInput([(("type",), f"unknown control {kind!r}")])
        cid = next(self._cids)
        fut = self._loop.create_future()
        run.acks[cid] = fut
        if not self.pool.send(run.slot, ("control", run.id, cid, kind, payload)):
            run.acks.pop(cid, None)
            raise Conflict(f"run {run_id} is ending (its worker is gone)")
        timeout = self.settings.control_timeout_s if timeout is None else timeout
        try:
            event = await asyncio.wait_for(asyncio.shield(fut), timeout)
        except TimeoutError:
            return False, None
        return True, event

    async def subscribe(self, run_id: str) -> Subscription:
        """Hello, the history so far (decimated), then live messages until the run ends.

        A run that has ended gets hello, its recorded series (decimated) and its final
        status, then the subscription ends.
        """
        run = self._live.get(run_id)
        if run is not None:
            if self.broker.clients(run_id) >= self.settings.max_clients_per_run:
                raise LimitExceeded(f"run {run_id} already has {self.settings.max_clients_per_run} "
                                    "clients, the most this server allows")
            return self.broker.subscribe(run_id, [self._hello(self._live_view(run))])
        view = await self.get(run_id)  # NotFound
        rows = await asyncio.to_thread(self.storage.read_series, run_id,
                                       view["scenario"]["record_rate"])
        stride = max(1.0, view["scenario"]["record_rate"] / view["options"].get("frame_rate", 30))
        if len(rows):
            rows = rows[np.unique(np.r_[np.arange(0, len(rows), stride).astype(int), len(rows) - 1])]
        msgs = [self._hello(view)]
        msgs += self.broker.history_messages(run_id, decimate(rows, self.settings.history_rows))
        msgs.append(self._status_message(view["id"], view["status"], view["reason"],
                                         view["t_end"], view["metrics"], final=True))
        sub = self.broker.new_subscription(run_id)
        sub.maxsize = max(sub.maxsize, len(msgs) + 1)
        for m in msgs:
            sub.put(m)
        sub.end()
        return sub

    def _hello(self, view: dict) -> Message:
        sc = view["scenario"]
        return Message("hello", view["id"], body={
            "protocol": PROTOCOL_VERSION, "status": view["status"], "reason": view["reason"],
            "scenario": sc, "name": sc["name"], "law": sc["controller"]["law"],
            "columns": list(COLUMNS), "record_rate": sc["record_rate"],
            "duration": sc["duration"], "frame_rate": view["options"].get("frame_rate"),
            "speed": view["options"].get("speed"), "paused": view["paused"],
            "t": view["t_end"], "group": view["group"], "events": view["events"]})

    def _status_message(self, run_id: str, status: str, reason: str | None, t: float,
                        metrics: dict | None = None, final: bool = False) -> Message:
        return Message("status", run_id, body={"status": status, "reason": reason, "t": t,
                                               "metrics": metrics, "final": final}, final=final)

    # --- dispatch -------------------------------------------------------------------------

    def _dispatch(self) -> None:
        if self._stopping:
            return
        for slot in self.pool.slots:
            if not self._queue:
                return
            if slot.state != "idle":
                continue
            run = self._queue.popleft()
            options = {"speed": run.speed, "frame_rate": run.frame_rate, "paused": run.paused}
            if not self.pool.send(slot, ("run", run.id, run.scenario_json, options)):
                self._queue.appendleft(run)  # that worker is gone; its exit comes separately
                slot.state = "dead"
                continue
            slot.state, slot.run_id = "busy", run.id
            run.slot = slot
            run.started = time.time()
            self._set_status(run, "paused" if run.paused else "running", started=run.started)

    def _set_status(self, run: LiveRun, status: str, **extra) -> None:
        run.status = status
        self.storage.update_run(run.id, status=status, **extra)
        self.broker.publish(run.id, self._status_message(run.id, status, None, run.t))

    # --- messages from workers (event loop thread) ----------------------------------------

    def _on_chunk(self, msg: tuple) -> None:
        """From a reader thread: store recorded rows (not on the event loop)."""
        _, run_id, start, rows, t_sim = msg
        if self.storage.append_rows(run_id, start, rows, t_sim):
            self._rows[run_id] = start + len(rows)

    def _on_message(self, slot: WorkerSlot, gen: int, msg: tuple) -> None:
        if gen != slot.gen:
            return
        kind = msg[0]
        try:
            if kind == "ready":
                slot.state, slot.ready_at, slot.failures = "idle", time.monotonic(), 0
                log.info("worker %d ready (warm-up %.1f s)", slot.index, msg[2])
                self._dispatch()
                return
            run = self._live.get(msg[1])
            if kind == "end":
                self._on_end(slot, *msg[1:])
                return
            if run is None or run.slot is not slot:
                return  # a run that was cancelled or already failed
            if kind == "frames":
                _, _, produced, t_sim, rows = msg
                run.t = t_sim
                self.broker.publish(run.id, frames_message(run.id, rows, produced=produced,
                                                           t_sim=t_sim))
            elif kind == "event":
                _, _, cid, event = msg
                run.events.append(event)
                self.storage.update_run(run.id, events=run.events)
                self.broker.publish(run.id, Message("event", run.id, body={"event": event}))
                if event["type"] == "pause":
                    self._set_status(run, "paused")
                elif event["type"] == "resume":
                    self._set_status(run, "running")
                fut = run.acks.pop(cid, None)
                if fut is not None and not fut.done():
                    fut.set_result(event)
            elif kind == "rejected":
                _, _, cid, lines = msg
                fut = run.acks.pop(cid, None)
                if fut is not None and not fut.done():
                    fut.set_exception(InvalidInput([((), line) for line in lines]))
        except Exception:  # never let one message take the loop's callback down silently
            log.exception("handling %s from worker %d", kind, slot.index)

    def _on_end(self, slot: WorkerSlot, run_id: str, status: str, reason: str | None,
                t_end: float, metrics: dict | None, stats: dict) -> None:
        if slot.run_id == run_id:
            slot.run_id = None
            slot.state = "idle"
        run = self._live.get(run_id)
        if run is not None:
            run.t = t_end
            if status == "stopped":
                status, reason = "interrupted", self._interrupted_reason(run)
            self._finalize(run, status, reason, metrics)
        self._dispatch()

    def _on_exit(self, slot: WorkerSlot, gen: int, exitcode: int | None) -> None:
        if gen != slot.gen:
            return
        was_ready = slot.ready_at is not None
        run_id, slot.run_id, slot.state = slot.run_id, None, "dead"
        run = self._live.get(run_id) if run_id else None
        if run is not None:
            self._finalize(run, "failed", (
                f"the worker process running this run died ({_exit_sentence(exitcode)}) at "
                f"t = {run.t:.2f} s; what was recorded until then is kept."))
        if self._stopping or self.pool.closing:
            return
        log.warning("worker %d (pid %s) exited (%s); starting a new one", slot.index, slot.pid,
                    _exit_sentence(exitcode))
        slot.failures = 0 if was_ready else slot.failures + 1
        delay = 0.0 if slot.failures == 0 else min(30.0, 2.0 ** slot.failures)
        self._loop.call_later(delay, self._respawn, slot, gen)

    def _respawn(self, slot: WorkerSlot, gen: int) -> None:
        if self._stopping or self.pool.closing or slot.gen != gen:
            return
        try:
            self.pool.spawn(slot)
        except OSError:
            log.exception("could not start a worker; trying again")
            slot.failures += 1
            self._loop.call_later(min(30.0, 2.0 ** slot.failures), self._respawn, slot, gen)

    # --- endings --------------------------------------------------------------------------

    def _finalize(self, run: LiveRun, status: str, reason: str | None,
                  metrics: dict | None = None) -> None:
        if run.id not in self._live:
            return
        del self._live[run.id]
        try:
            self._queue.remove(run)
        except ValueError:
            pass
        metrics = clean(metrics) if metrics else None
        now = time.time()
        try:
            self.storage.update_run(run.id, status=status, reason=reason, finished=now,
                                    metrics=metrics, events=run.events, t_end=run.t)
        except Exception:  # the record stays live in the database: swept at the next start
            log.exception("could not store the end of run %s", run.id)
        self.broker.publish(run.id, self._status_message(run.id, status, reason, run.t, metrics,
                                                         final=True))
        self.broker.close(run.id)
        self._rows.pop(run.id, None)
        for fut in run.acks.values():
            if not fut.done():
                fut.set_exception(Conflict(f"run {run.id} ended ({status})"))
                fut.exception()  # retrieved: no "never retrieved" warning if nobody waits
        run.acks.clear()
        run.ended.set()
        log.info("run %s %s%s", run.id, status, f": {reason}" if reason else "")
