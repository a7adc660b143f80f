"""A study spec's per-value checks, in processes of their own, within a time budget.

Every axis value of a Study is a Scenario validation (:meth:`studies.spec.Study.value_check`):
10,000 grid values take about a second of CPU, 300 whole ``reference`` scenarios about two.
Run in a thread of the server, they held its interpreter's lock against the event loop (with
three clients looping such specs, ``/api/health`` answered in 130 ms at p99), and a check past
its budget ran on after its 422 (issue 25 item 2). Here :class:`SpecChecks` hands each check
to a checker process: the event loop only pickles the parsed Study to it and reads back the
refused values (:class:`ValuesRefused`) or what the study keeps of its checks
(:class:`studies.spec.CheckedValues`: its base scenario). A check past ``spec_check_budget_s``
has its process killed, and gone, before its 422 is sent; so has one whose request was
cancelled (its client left).

Checkers are forked from the workers' forkserver (:func:`server.pool.worker_context`), as
much lower in CPU priority as the workers (``worker_nice``), and kept for the next check:
``spec_checkers`` of them at most, started as checks need them and ended with the study
service. A check waits for a free checker; its budget counts from when it starts on one.
Everything here but the checkers' own loop (:func:`checker_main`) runs on the event loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

from pydantic import ValidationError

from server.pool import worker_context
from studies.spec import CheckedValues, Study

log = logging.getLogger("auv_ppc.studies")

#: seconds a new checker may take to say it is ready (its imports, once forked; more if the
#: forkserver it is forked from is still loading the simulation)
START_TIMEOUT_S = 300.0
#: seconds a killed checker may take to be gone
END_TIMEOUT_S = 10.0
#: what a new checker sends first, once it can take checks
READY = "ready"


class ValuesRefused(Exception):
    """The checks refused values: ``errors`` are the Study's ValidationError's, as
    ``ValidationError.errors()`` gives them (``loc`` from the Study's root)."""

    def __init__(self, errors: list[dict[str, Any]]):
        super().__init__(f"{len(errors)} refused values")
        self.errors = errors


@dataclass(frozen=True)
class _Refused:
    """A checker's answer when the checks refused values (picklable, unlike the error)."""

    errors: list[dict[str, Any]]


@dataclass(frozen=True)
class _Failed:
    """A checker's answer when its checks raised something else: a defect, said as text."""

    error: str


def checker_main(conn: Connection, nice: int) -> None:
    """A checker process: ``nice`` lower in CPU priority, then one check per Study received
    on ``conn``, each answered with its CheckedValues, a _Refused or a _Failed, until the
    server closes its end."""
    if nice > 0:
        with contextlib.suppress(OSError):
            os.nice(nice)
    conn.send(READY)
    while True:
        try:
            study: Study = conn.recv()
        except (EOFError, OSError):
            return
        answer: CheckedValues | _Refused | _Failed
        try:
            answer = study.value_check()
        except ValidationError as exc:
            answer = _Refused([dict(e) for e in exc.errors()])
        except Exception as exc:  # noqa: BLE001 - the server says it; this checker stays usable
            answer = _Failed(f"{type(exc).__name__}: {exc}")
        conn.send(answer)


@dataclass(eq=False)
class Checker:
    """One checker process and the server's end of its pipe."""

    process: BaseProcess
    conn: Connection
    #: killed, or being killed (it is ended once)
    ended: bool = False


async def _readable(fd: int, timeout: float) -> None:
    """Until ``fd`` can be read (TimeoutError after ``timeout`` s), without a thread."""
    loop = asyncio.get_running_loop()
    ready: asyncio.Future[None] = loop.create_future()

    def readable() -> None:
        if not ready.done():
            ready.set_result(None)

    loop.add_reader(fd, readable)
    try:
        await asyncio.wait_for(ready, timeout)
    finally:
        loop.remove_reader(fd)


class SpecChecks:
    """The study service's checker processes: :meth:`check` a Study's values within
    ``budget_s``, on at most ``size`` checkers at once."""

    def __init__(self, size: int, budget_s: float, nice: int = 0):
        self.size = size
        self.budget_s = budget_s
        self.nice = nice
        #: checkers waiting for a check, and those checking now
        self.idle: list[Checker] = []
        self.busy: set[Checker] = set()
        self.closed = False
        self._free: asyncio.Semaphore | None = None  # made on the loop that uses it (start)

    def start(self) -> None:
        """On the service's event loop, before the first check."""
        self._free = asyncio.Semaphore(self.size)
        self.closed = False

    async def stop(self) -> None:
        """End every checker, idle or checking (a check under way then raises)."""
        self.closed = True
        checkers = [*self.idle, *self.busy]
        self.idle.clear()
        await asyncio.gather(*(self._end(c) for c in checkers))

    def pids(self) -> list[int]:
        """The process ids of the checkers alive now."""
        return [c.process.pid for c in (*self.idle, *self.busy) if c.process.pid is not None]

    async def check(self, study: Study) -> Study:
        """``study`` checked value by value in a checker process (it adopts the answer).
        Raises ValuesRefused naming the refused values, TimeoutError past the budget (the
        checker is then gone), RuntimeError if the checker failed."""
        if self._free is None:
            raise RuntimeError("the spec checks have not started")
        async with self._free:
            if self.closed:
                raise RuntimeError("the server is stopping")
            checker = await self._checker()
            self.busy.add(checker)
            answer: Any = None
            try:
                checker.conn.send(study)
                await _readable(checker.conn.fileno(), self.budget_s)
                answer = checker.conn.recv()
            except TimeoutError:  # past its budget (an OSError too: not one of the next)
                raise
            except (EOFError, OSError) as exc:  # it died, or its pipe broke
                answer = _Failed(f"the checker process ended ({checker.process.exitcode}): {exc}")
            finally:
                self.busy.discard(checker)
                if isinstance(answer, CheckedValues | _Refused) and not self.closed:
                    self.idle.append(checker)
                else:  # past its budget, failed, cancelled (its client left) or stopping
                    await asyncio.shield(self._end(checker))
        if isinstance(answer, _Refused):
            raise ValuesRefused(answer.errors)
        if isinstance(answer, _Failed):
            raise RuntimeError(f"a study spec's checks failed: {answer.error}")
        return study.adopt(answer)

    async def _checker(self) -> Checker:
        """An idle checker still alive (one that died meanwhile is ended), else a new one."""
        while self.idle:
            checker = self.idle.pop()
            if checker.process.is_alive():
                return checker
            await self._end(checker)
        return await self._spawn()

    async def _spawn(self) -> Checker:
        """A new checker, ready for a check (it has sent READY)."""
        ctx = worker_context()
        ours, theirs = ctx.Pipe()
        process = ctx.Process(
            target=checker_main, args=(theirs, self.nice), name="auv-ppc-spec-check", daemon=True
        )
        checker = Checker(process, ours)
        # a fork through the forkserver: a thread waits for it, which may be loading still
        started = asyncio.ensure_future(asyncio.to_thread(process.start))
        try:
            await asyncio.shield(started)
            theirs.close()
            await _readable(ours.fileno(), START_TIMEOUT_S)
            if ours.recv() != READY:
                raise RuntimeError("a spec checker started without saying it was ready")
        except BaseException:
            # once it has started, it is ended (a cancelled request leaves no checker behind)
            started.add_done_callback(lambda _: asyncio.ensure_future(self._end(checker)))
            raise
        return checker

    async def _end(self, checker: Checker) -> None:
        """Kill ``checker`` and wait until its process is gone (once: a second call, from
        the check it was doing when the service stopped, returns at once)."""
        if checker.ended:
            return
        checker.ended = True
        process = checker.process
        if process.pid is not None:  # started
            with contextlib.suppress(OSError):
                process.kill()
            try:
                await _readable(process.sentinel, END_TIMEOUT_S)
            except TimeoutError:
                log.warning("a spec checker (pid %s) did not end within %g s", process.pid, END_TIMEOUT_S)
            else:
                process.join(0)
        with contextlib.suppress(OSError):
            checker.conn.close()


__all__ = ["Checker", "SpecChecks", "ValuesRefused", "checker_main"]
