"""Worker respawn: a worker that dies fails the runs it hosted and is replaced.

A worker that dies after it was ready is replaced at once; one that keeps dying before it
is ever ready (a broken install, no memory) is retried with an exponential back-off of up to
30 s, so the service goes on serving what it can and does not spin. Runs on the event loop.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import time
from collections.abc import Callable

from server.pool import WorkerPool, WorkerSlot

log = logging.getLogger("auv_ppc.pool")

MAX_BACKOFF_S = 30.0


def exit_sentence(code: int | None) -> str:
    """How a process ended, in words: ``killed by SIGKILL``, ``exit code 3``."""
    if code is None:
        return "its exit code is unknown"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name}"
    return f"exit code {code}"


class Supervisor:
    def __init__(self, pool: WorkerPool, on_death: Callable[[str, int | None], None]):
        """``on_death(run_id, exitcode)`` is told of each run a dead worker was hosting."""
        self.pool = pool
        self.on_death = on_death
        self.stopping = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self.started_at: float | None = None  # time.monotonic() at start
        #: seconds from the start until every worker was first ready (None until then)
        self.ready_after_s: float | None = None
        #: set once, when every worker is first ready (the first warm-up is over)
        self.all_ready = asyncio.Event()

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.started_at = time.monotonic()
        self.pool.start(loop)

    def ready(self, slot: WorkerSlot, warmup_s: float, inherited: bool) -> None:
        """A worker sent its Ready message (on the loop)."""
        slot.state, slot.ready_at, slot.failures = "idle", time.monotonic(), 0
        slot.inherited = inherited
        how = "forked warm" if inherited else "loaded or compiled the simulation itself"
        log.info("worker %d ready (warm-up %.3f s, %s)", slot.index, warmup_s, how)
        if not self.all_ready.is_set() and all(s.ready for s in self.pool.slots):
            assert self.started_at is not None
            self.ready_after_s = slot.ready_at - self.started_at
            n = len(self.pool.slots)
            log.info("workers ready (%d of %d) after %.1f s", n, n, self.ready_after_s)
            self.all_ready.set()

    def exited(self, slot: WorkerSlot, gen: int, exitcode: int | None) -> None:
        if gen != slot.gen:
            return
        was_ready = slot.ready_at is not None
        run_ids, slot.run_ids, slot.state = slot.run_ids, set(), "dead"
        for run_id in sorted(run_ids):
            self.on_death(run_id, exitcode)
        if self.stopping or self.pool.closing:
            return
        log.warning(
            "worker %d (pid %s) exited (%s); starting a new one",
            slot.index,
            slot.pid,
            exit_sentence(exitcode),
        )
        slot.failures = 0 if was_ready else slot.failures + 1
        self._later(0.0 if slot.failures == 0 else min(MAX_BACKOFF_S, 2.0**slot.failures), slot, gen)

    def _later(self, delay: float, slot: WorkerSlot, gen: int) -> None:
        assert self._loop is not None
        self._loop.call_later(delay, self._respawn, slot, gen)

    def _respawn(self, slot: WorkerSlot, gen: int) -> None:
        if self.stopping or self.pool.closing or slot.gen != gen:
            return
        try:
            self.pool.spawn(slot)
        except OSError:
            log.exception("could not start a worker; trying again")
            slot.failures += 1
            self._later(min(MAX_BACKOFF_S, 2.0**slot.failures), slot, gen)

    async def stop(self, timeout: float) -> None:
        self.stopping = True
        await self.pool.stop(timeout=timeout)
