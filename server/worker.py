"""The worker process: runs one Simulation at a time and streams it back over a pipe.

Forked from the pool's forkserver (or started with ``spawn`` where there is none, see
:mod:`server.pool`); imports nothing of the web stack (sim_core, numpy, pydantic and
:mod:`server.messages` only). It runs a tiny warm-up simulation before it says ``ready``
(milliseconds when forked from the warm forkserver, a cache load or a compile otherwise),
then serves runs.

The pipe carries the typed messages of :mod:`server.messages` both ways.

Pacing: the run advances in chunks of 1 / frame_rate simulated seconds, always the same
chunks whatever the speed, so a run's numbers do not depend on its speed, pauses or the
machine's load (chunk boundaries are where the integrator stops). At speed s the frames of
simulated time t are released at wall time t0 + t / s; at "max" as soon as computed,
batched about frame_rate times per wall second. Controls are applied between chunks.
"""

from __future__ import annotations

import os
import signal
import time
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError

from server.messages import (
    Applied,
    Chunk,
    ControlRun,
    Ended,
    Exit,
    Frames,
    FromWorker,
    Ready,
    Rejected,
    StartRun,
    StopRun,
)
from sim_core.errors import describe
from sim_core.outcome import EndCause
from sim_core.sampling import thin_rows
from sim_core.scenario import Scenario
from sim_core.simulate import COLUMNS, Simulation

STORE_EVERY_S = 0.5  # wall seconds between chunks sent for storage
STORE_MAX_ROWS = 8192
#: at high speeds a frames message is thinned evenly to this many rows (the newest kept):
#: about 2 x frame_rate messages a second of at most this many rows bound the server's
#: streaming work per run, however fast the run computes; storage gets every row
MAX_ROWS_PER_MESSAGE = 512


def main(conn: Connection, warmup: bool = True) -> None:
    """Process entry point."""
    # Ctrl-C in a terminal reaches the whole process group: the server decides when we stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    t0 = time.perf_counter()
    inherited = compiled_in_memory()
    if warmup:
        warm_up()
    try:
        conn.send(Ready(os.getpid(), time.perf_counter() - t0, inherited))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return  # the server is gone
            if isinstance(msg, Exit):
                return
            if isinstance(msg, StartRun):
                Run(conn, msg).execute()
            # a control for a run that has already ended: nothing to do
    except (BrokenPipeError, EOFError, ConnectionResetError):
        return


def _die_with_parent() -> None:
    """Linux: SIGKILL this worker when its parent ends (the forkserver, which exits when the
    server's process does; under ``spawn``, the server's event loop thread), so a server
    killed outright leaves no worker behind even mid-chunk.
    Elsewhere the worker notices the closed pipe at its next step boundary."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def compiled_in_memory() -> bool:
    """Whether this process already holds the compiled integrator (numba compiles or loads
    it at its first call; a worker forked from the warm forkserver inherits it)."""
    from sim_core import integrators

    # a numba dispatcher (typed as the Python function it compiles): its compiled signatures
    return bool(getattr(integrators.advance, "signatures", ()))


def warm_up() -> None:
    """Compile the closed loop and the integrators (numba) before taking a run."""
    sim = Simulation(Scenario(duration=0.02))
    sim.advance(0.02)
    sim.set_gains(K2=60.0)
    sim.result()


class Run:
    def __init__(self, conn: Connection, start: StartRun):
        self.conn = conn
        self.run_id = start.run_id
        self.scenario_json = start.scenario_json
        self.speed: float | Literal["max"] = start.speed
        self.frame_rate = float(start.frame_rate)
        self.paused = start.paused
        self.stop_status: Literal["cancelled", "stopped"] | None = None
        self.events: list[dict[str, Any]] = []
        self.pending: list[np.ndarray] = []  # frames computed, not yet released
        self.store: list[np.ndarray] = []
        self.store_start = 0
        self.store_rows = 0
        self.last_store = time.monotonic()
        self.last_flush = 0.0
        self.next_k = 0
        self.sent_last_row = -1

    # --- the loop ---------------------------------------------------------------------

    def execute(self) -> None:
        try:
            self._execute()
        except (BrokenPipeError, EOFError, ConnectionResetError):
            raise
        except Exception as exc:  # a bug, not a numerical problem (those are statuses)
            try:
                self._store()  # keep what was recorded
            except (BrokenPipeError, EOFError, ConnectionResetError):
                raise
            except Exception:  # pragma: no cover
                pass
            self._send(
                Ended(
                    self.run_id,
                    "failed",
                    EndCause.ERROR,
                    f"the run failed inside its worker: {type(exc).__name__}: {exc}",
                    getattr(getattr(self, "sim", None), "t", 0.0),
                    None,
                    {},
                )
            )

    def _execute(self) -> None:
        sc = Scenario.model_validate_json(self.scenario_json)
        self.sim = sim = Simulation(sc)
        self.stride = sc.record_rate / self.frame_rate
        self.chunk_s = 1.0 / self.frame_rate
        # row 0: the initial state, released at once
        self._collect(0, sim.rows_recorded)
        self._flush()
        self._anchor()
        while not sim.done:
            self._controls(block=False)
            while self.paused and self.stop_status is None:
                self._controls(block=True)
            if self.stop_status is not None:
                break
            a, b = sim.advance(self.chunk_s)
            self._collect(a, b)
            if self.speed != "max":
                self._wait_until(self.wall0 + (sim.t - self.sim0) / self.speed)
            # about frame_rate messages per wall second at most, whatever the speed
            if time.monotonic() - self.last_flush >= 0.5 / self.frame_rate:
                self._flush()
            if time.monotonic() - self.last_store >= STORE_EVERY_S or self.store_rows >= STORE_MAX_ROWS:
                self._store()
        self._finish()

    def _finish(self) -> None:
        sim = self.sim
        n = sim.rows_recorded
        if n and self.sent_last_row != n - 1:  # the client always sees the final state
            self.pending.append(self._table(n - 1, n))
            self.sent_last_row = n - 1
        self._flush()
        self._store()
        if self.stop_status is not None:
            cause = EndCause.CANCELLED if self.stop_status == "cancelled" else EndCause.INTERRUPTED
            self._send(Ended(self.run_id, self.stop_status, cause, None, sim.t, None, sim.stats()))
            return
        res = sim.result()
        status: Literal["finished", "diverged"] = "finished" if res.status == "finished" else "diverged"
        self._send(Ended(self.run_id, status, res.end_cause, res.reason, sim.t, res.metrics, sim.stats()))

    # --- frames and storage -------------------------------------------------------------

    def _table(self, a: int, b: int) -> np.ndarray:
        rows = self.sim.rows(a, b)
        return np.column_stack([rows[c] for c in COLUMNS])

    def _collect(self, a: int, b: int) -> None:
        if b <= a:
            return
        table = self._table(a, b)
        self.store.append(table[:, 1:].astype(np.float32))
        self.store_rows += b - a
        idx = []
        while True:
            r = int(round(self.next_k * self.stride)) if self.stride > 1 else self.next_k
            if r >= b:
                break
            if r >= a:
                idx.append(r - a)
            self.next_k += 1
        if idx:
            self.pending.append(table[idx])
            self.sent_last_row = a + idx[-1]

    def _flush(self) -> None:
        if self.pending:
            rows = np.concatenate(self.pending) if len(self.pending) > 1 else self.pending[0]
            self.pending = []
            rows = thin_rows(rows, MAX_ROWS_PER_MESSAGE)
            self._send(Frames(self.run_id, time.time(), self.sim.t, rows))
        self.last_flush = time.monotonic()

    def _store(self) -> None:
        if self.store:
            rows = np.concatenate(self.store)
            self._send(Chunk(self.run_id, self.store_start, rows, self.sim.t))
            self.store_start += len(rows)
            self.store, self.store_rows = [], 0
        self.last_store = time.monotonic()

    # --- pacing and controls ------------------------------------------------------------

    def _anchor(self) -> None:
        self.wall0 = time.monotonic()
        self.sim0 = self.sim.t

    def _wait_until(self, deadline: float) -> None:
        while True:
            now = time.monotonic()
            if now >= deadline:
                if now - deadline > 1.0:  # far behind (a slow stretch): do not sprint after it
                    self._anchor()
                return
            if self.conn.poll(deadline - now):
                self._controls(block=False)
                if self.stop_status is not None or self.paused or self.speed == "max":
                    return
                # a speed change re-anchors: recompute the deadline
                deadline = self.wall0 + (self.sim.t - self.sim0) / self.speed

    def _controls(self, block: bool) -> None:
        """Apply every control waiting in the pipe (block: wait for one first)."""
        if block:
            self._flush()
            if not self.conn.poll(1.0):
                return
        while self.conn.poll(0):
            msg = self.conn.recv()
            if isinstance(msg, Exit):
                self.stop_status = "stopped"
                return
            if isinstance(msg, StopRun) and msg.run_id == self.run_id:
                self.stop_status = "cancelled" if msg.why == "cancel" else "stopped"
                return
            if isinstance(msg, ControlRun) and msg.run_id == self.run_id:
                self._apply(msg.control_id, msg.kind, msg.payload)

    def _apply(self, cid: int, kind: str, payload: Any) -> None:
        sim = self.sim
        # the frames up to this boundary go out before the event that follows them
        self._flush()
        event: dict[str, Any] = {"t": sim.t, "type": kind, "wall": time.time()}
        if kind == "set_gains":
            try:
                gains = sim.set_gains(**payload)
            except ValidationError as exc:  # refused, nothing changed
                self._send(Rejected(self.run_id, cid, describe(exc)))
                return
            event["changes"] = payload
            event["gains"] = gains.model_dump(mode="json")
        elif kind == "pause":
            self.paused = True
        elif kind == "resume":
            self.paused = False
            self._anchor()
        elif kind == "speed":
            self.speed = payload if payload == "max" else float(payload)
            event["speed"] = self.speed
            self._anchor()
        else:
            self._send(Rejected(self.run_id, cid, [f"unknown control {kind!r}"]))
            return
        self.events.append(event)
        self._send(Applied(self.run_id, cid, event))

    def _send(self, msg: FromWorker) -> None:
        self.conn.send(msg)
