"""Placement of live runs: the queue, which worker has CPU for a run, and when queued runs start.

A run starts on the worker whose committed CPU leaves room for it (:func:`server.costs.choose`);
runs that find none wait in line, in order, and their watchers are told their place and an
estimate of their wait (:func:`server.costs.queue_waits`), coalesced to one estimate per burst
of creations and ends, and again every second while runs wait. Like the lifecycle that owns it,
it runs on the event loop only.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable

from server.broker import RunBroker
from server.costs import CostBook, Ending, SlotLoad, choose, held_speed, need, queue_waits
from server.liverun import LiveRun
from server.messages import StartRun
from server.model import RunStatus
from server.pool import WorkerPool
from server.protocol import StatusPayload, status_message
from server.settings import Settings


class Placement:
    def __init__(
        self,
        settings: Settings,
        pool: WorkerPool,
        runs: dict[str, LiveRun],
        broker: RunBroker,
        loop: Callable[[], asyncio.AbstractEventLoop],
        stopping: Callable[[], bool],
        on_start: Callable[[LiveRun], None],
    ):
        """``runs``: the lifecycle's live runs (shared, not copied); ``on_start``: told each run
        placed on a worker, after its ``slot`` is set."""
        self.settings = settings
        self.pool = pool
        self.runs = runs
        self.broker = broker
        self.loop = loop
        self.stopping = stopping
        self.on_start = on_start
        self.queue: deque[LiveRun] = deque()
        self.costs = CostBook()
        self._queue_timer: asyncio.TimerHandle | None = None

    def run_cost(self, run: LiveRun) -> float:
        return run.cost if run.cost is not None else self.costs.estimate(run.scenario)

    def committed(self, run: LiveRun) -> float:
        """Cores a live run on a worker commits (0 once it has ended)."""
        if not run.status.live:
            return 0.0
        return need(held_speed(run.speed, run.admitted_speed), self.run_cost(run), run.paused)

    def slot_loads(self) -> list[SlotLoad]:
        """The ready workers as placement sees them."""
        out = []
        for slot in self.pool.slots:
            if not slot.ready:
                continue
            hosted = [self.runs[i] for i in slot.run_ids if i in self.runs]
            out.append(SlotLoad(slot.index, sum(self.committed(r) for r in hosted), len(slot.run_ids)))
        return out

    def startable(self, wanted: list[float], loads: list[SlotLoad]) -> int:
        """How many runs needing ``wanted`` cores would start now (none while runs queue)."""
        if self.queue:
            return 0
        waits = queue_waits(
            loads, [], wanted, self.settings.worker_load_limit, self.settings.max_runs_per_worker
        )
        return sum(1 for w in waits if w == 0.0)

    def dispatch(self) -> None:
        """Start queued runs, in order, on the workers that have CPU for them."""
        if self.stopping():
            return
        s = self.settings
        while self.queue:
            run = self.queue[0]
            loads = self.slot_loads()
            index = choose(loads, self.committed(run), s.worker_load_limit, s.max_runs_per_worker)
            if index is None:
                break
            slot = self.pool.slots[index]
            start = StartRun(
                run.id, run.scenario_json, run.speed, run.frame_rate, run.paused, s.chunk_budget_s
            )
            if not self.pool.send(slot, start):
                slot.state = "dead"  # that worker is gone; its exit comes separately
                continue
            self.queue.popleft()
            slot.run_ids.add(run.id)
            slot.state = "busy"
            run.slot = slot
            run.queue_info = None
            self.on_start(run)
        for k, run in enumerate(self.queue, start=1):  # the places now; the waits soon
            if run.queue_info is None or run.queue_info[0] != k:
                run.queue_info = (k, run.queue_info[1] if run.queue_info else None)
        if self.queue and (self._queue_timer is None or self._queue_timer.when() > self.loop().time() + 0.2):
            self._tell_queue_in(0.1)  # at most one estimate per burst of creations and ends

    def _tell_queue_in(self, delay: float) -> None:
        if self._queue_timer is not None:
            self._queue_timer.cancel()
        self._queue_timer = self.loop().call_later(delay, self.tell_queue)

    def tell_queue(self) -> None:
        """Tell each queued run's watchers its place in line and its wait, when they change
        (the wait by a second or more); again every second while runs wait."""
        self._queue_timer = None
        if not self.queue or self.stopping():
            return
        s = self.settings
        endings = []
        for run in self.runs.values():
            if run.slot is None or not run.status.live:
                continue
            remaining = None
            if run.speed != "max" and not run.paused:
                remaining = max(0.0, run.scenario.duration - run.t) / float(run.speed)
            endings.append(Ending(run.slot.index, self.committed(run), remaining))
        queued = list(self.queue)[:1000]  # the rest: their place, no estimate
        waits = queue_waits(
            self.slot_loads(),
            endings,
            [self.committed(r) for r in queued],
            s.worker_load_limit,
            s.max_runs_per_worker,
        )
        for k, run in enumerate(self.queue, start=1):
            wait = waits[k - 1] if k <= len(waits) else None
            info = (k, None if wait is None else float(round(wait)))
            told = run.told_queue
            if (
                told is None
                or told[0] != k
                or (told[1] is None) != (wait is None)
                or (told[1] is not None and wait is not None and abs(told[1] - wait) >= 1.0)
            ):
                run.queue_info = run.told_queue = info
                payload = StatusPayload(
                    status=RunStatus.QUEUED, t=run.t, queue_position=info[0], queue_wait_s=info[1]
                )
                self.broker.publish(run.id, status_message(run.id, payload))
            else:
                run.queue_info = (k, told[1])
        self._tell_queue_in(1.0)
