"""A fixed number of worker processes, one pipe each, forked from a warm forkserver.

Workers are started with multiprocessing's ``forkserver`` where there is one (Linux): the
forkserver is a single-threaded process started once per server, which imports
:mod:`server.preload` (the simulation, compiled or loaded from numba's cache) and then
forks a worker per request. A new or replaced worker is therefore warm within milliseconds
and shares the compiled code's pages with its siblings. Elsewhere they are started with
``spawn`` and each loads the cache itself (about 2 s).

The pool only owns processes and pipes; which runs a worker hosts is the lifecycle's
business (:mod:`server.lifecycle` keeps ``slot.state`` and ``slot.run_ids``), and what to do
when one dies is the supervisor's (:mod:`server.supervisor`).

Threads: each worker has one reader thread that blocks on its pipe. It hands storage
chunks to ``on_chunk`` right there (which only queues them for the storage writer thread)
and everything else to the event loop with ``call_soon_threadsafe``; it never touches the
service's state. When the pipe closes, the worker has exited (or was killed): the thread
reports its exit code to the loop. ``send`` may be called from any thread (a lock per pipe).
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Literal

from server import worker
from server.messages import Chunk, Exit, FromWorker, ToWorker

SlotState = Literal["starting", "idle", "busy", "dead"]
#: the states of a worker that has sent its Ready message (warm), until it dies or is replaced
READY_STATES: frozenset[SlotState] = frozenset({"idle", "busy"})

log = logging.getLogger("auv_ppc.pool")


def post(loop: asyncio.AbstractEventLoop | None, fn: Callable[..., None], *args: object) -> None:
    """From any thread: run ``fn(*args)`` on ``loop`` soon (nothing if it is gone or closing)."""
    if loop is None or loop.is_closed():
        return
    try:
        loop.call_soon_threadsafe(fn, *args)
    except RuntimeError:  # the loop closed meanwhile
        pass


def worker_context() -> multiprocessing.context.ForkServerContext | multiprocessing.context.SpawnContext:
    """The multiprocessing context workers are started with: the forkserver (preloading
    :mod:`server.preload`) on Linux, ``spawn`` elsewhere. The preload list is the process's
    one forkserver's and is read when that starts, at the first worker."""
    if sys.platform == "linux" and "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["__main__", "server.preload"])
        return ctx
    return multiprocessing.get_context("spawn")


def start_forkserver() -> None:
    """Start the workers' forkserver now, if they use one, rather than at the first worker:
    its imports and cache load (about 2 s) then overlap whatever the caller does next
    (``auv-ppc serve`` imports the web stack meanwhile). Harmless if it already runs."""
    ctx = worker_context()
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        forkserver.ensure_running()


@dataclass(eq=False)
class WorkerSlot:
    index: int
    gen: int = 0  # incremented at every (re)spawn; stale messages carry an older one
    process: multiprocessing.process.BaseProcess | None = None
    conn: Connection | None = None
    state: SlotState = "dead"
    #: the runs it hosts: live ones, and ended ones until it confirms their end
    run_ids: set[str] = field(default_factory=set)
    #: its process CPU time at its last two Load reports: (monotonic time, CPU s)
    cpu_marks: tuple[tuple[float, float], tuple[float, float]] | None = None
    pid: int | None = None
    spawned_at: float = 0.0
    ready_at: float | None = None
    failures: int = 0  # consecutive deaths before ready (backs off the respawn)
    inherited: bool = False  # its Ready said it was forked with the simulation compiled
    send_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    @property
    def cpu_share(self) -> float | None:
        """The CPU it used between its last two Load reports, in cores (None before two)."""
        if self.cpu_marks is None:
            return None
        (w0, c0), (w1, c1) = self.cpu_marks
        return (c1 - c0) / (w1 - w0) if w1 > w0 else None

    @property
    def ready(self) -> bool:
        """Alive and warm: it has sent its Ready message and takes runs without a warm-up."""
        return self.state in READY_STATES and self.alive


class WorkerPool:
    def __init__(
        self,
        size: int,
        *,
        warmup: bool,
        nice: int = 0,
        on_message: Callable[[WorkerSlot, int, FromWorker], None],
        on_exit: Callable[[WorkerSlot, int, int | None], None],
        on_chunk: Callable[[Chunk], None],
    ):
        self.size = size
        self.warmup = warmup
        self.nice = nice
        self.on_message = on_message
        self.on_exit = on_exit
        self.on_chunk = on_chunk
        self.slots = [WorkerSlot(i) for i in range(size)]
        self._ctx = worker_context()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.closing = False

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        for slot in self.slots:
            self.spawn(slot)

    def spawn(self, slot: WorkerSlot) -> None:
        """Start (or replace) the worker of a slot.

        Call from the event loop's thread: under ``spawn`` a worker dies with the thread that
        started it (Linux PR_SET_PDEATHSIG, see :func:`server.worker.main`), and the loop
        thread lives as long as the pool; a forked worker dies with the forkserver, which
        exits with this process.
        """
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=worker.main,
            args=(child, self.warmup, self.nice),
            daemon=True,
            name=f"auv-ppc-worker-{slot.index}",
        )
        proc.start()
        child.close()  # else the parent never sees EOF when the worker dies
        slot.gen += 1
        slot.process, slot.conn, slot.pid = proc, parent, proc.pid
        slot.state, slot.run_ids, slot.cpu_marks = "starting", set(), None
        slot.spawned_at, slot.ready_at, slot.inherited = time.monotonic(), None, False
        threading.Thread(
            target=self._read,
            args=(slot, slot.gen, parent, proc),
            daemon=True,
            name=f"auv-ppc-worker-{slot.index}-reader",
        ).start()
        log.info("worker %d started (pid %d)", slot.index, proc.pid)

    def send(self, slot: WorkerSlot, msg: ToWorker) -> bool:
        """Send a message; False if the worker is gone (its exit is reported separately)."""
        conn = slot.conn
        if conn is None:
            return False
        try:
            with slot.send_lock:
                conn.send(msg)
            return True
        except (BrokenPipeError, EOFError, OSError, ValueError):
            return False

    def kill(self, slot: WorkerSlot) -> None:
        proc = slot.process
        if proc is not None and proc.is_alive():
            log.warning("killing worker %d (pid %s)", slot.index, proc.pid)
            proc.kill()

    def _read(
        self, slot: WorkerSlot, gen: int, conn: Connection, proc: multiprocessing.process.BaseProcess
    ) -> None:
        try:
            while True:
                msg = conn.recv()
                if isinstance(msg, Chunk):
                    try:
                        self.on_chunk(msg)
                    except Exception:  # storage trouble must not stop the stream
                        log.exception("could not store rows of run %s", msg.run_id)
                else:
                    self._post(self.on_message, slot, gen, msg)
        except (EOFError, OSError):
            pass
        except Exception:  # an unreadable message: the worker cannot be trusted any more
            log.exception("worker %d sent an unreadable message; killing it", slot.index)
            proc.kill()
        proc.join(10)
        if proc.exitcode is None:  # pragma: no cover - closed its pipe but lives on
            proc.kill()
            proc.join(5)
        try:
            conn.close()
        except OSError:  # pragma: no cover
            pass
        self._post(self.on_exit, slot, gen, proc.exitcode)

    def _post(self, fn: Callable[..., None], *args: object) -> None:
        post(self._loop, fn, *args)

    async def stop(self, timeout: float) -> None:
        """Ask every worker to exit; kill those still there after ``timeout`` seconds."""
        self.closing = True
        for slot in self.slots:
            self.send(slot, Exit())
        procs = [s.process for s in self.slots if s.process is not None]

        def join_all() -> None:
            deadline = time.monotonic() + timeout
            for p in procs:
                p.join(max(0.0, deadline - time.monotonic()))
            for p in procs:
                if p.is_alive():
                    p.kill()
            for p in procs:
                p.join(5)

        await asyncio.to_thread(join_all)
