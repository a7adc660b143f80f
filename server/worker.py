"""The worker process: hosts many live runs at once and streams each back over one pipe.

Forked from the pool's forkserver (or started with ``spawn`` where there is none, see
:mod:`server.pool`); imports nothing of the web stack (sim_core, numpy, pydantic and
:mod:`server.messages` only). It runs a tiny warm-up simulation before it says ``ready``
(milliseconds when forked from the warm forkserver, a cache load or a compile otherwise),
then serves runs. The pipe carries the typed messages of :mod:`server.messages` both ways.

Chunks. A run advances in chunks of 1 / frame_rate simulated seconds, always the same chunks
whatever its speed, its pauses, the machine's load or the other runs it shares the worker
with, so a run's numbers are bit for bit those it has alone (chunk boundaries are where the
integrator stops). Controls are applied between chunks, at the boundary after the last chunk
computed, as they were when a worker held one run.

Scheduling (:class:`Host`). A paced run at speed s releases the frames of simulated time t
at wall time t0 + t / s. Its next chunk may be computed once the previous chunk's frames
are due (never more than one chunk ahead of the wall clock, so a control lands where it
would have), and must be computed before its own are due: the worker computes, among the
paced runs whose chunk may be computed, the one whose frames are due first (earliest
deadline first). "max" runs take what is left, the one that has used the least CPU first,
so they share it fairly, in slices that end before the next paced chunk may be computed.
A worker that cannot keep up slows its paced runs together: a run that falls more than a
second behind its clock re-anchors it (it does not sprint after lost time) and its frames say
``busy`` until it is on time again.

Costs. The worker measures the CPU each run's chunks take and reports, per run, the CPU
seconds per simulated second (:class:`~server.messages.Load`) after a run's first chunk and
about twice a second; the service admits runs by those costs (:mod:`server.lifecycle`).

A run that raises, even ``SystemExit`` or ``MemoryError``, ends itself (``failed``, end cause
``error``) and the others go on; a chunk that takes more steps than its budget or more CPU
than ``chunk_budget_s`` ends its run (``chunk_budget``) so it cannot hold the others up.
"""

from __future__ import annotations

import heapq
import os
import signal
import time
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError

from server.heap import freeze_heap
from server.messages import (
    Applied,
    Chunk,
    ControlRun,
    Ended,
    Exit,
    Frames,
    FromWorker,
    Load,
    Ready,
    Rejected,
    StartRun,
    StopRun,
)
from sim_core.errors import describe
from sim_core.outcome import EndCause
from sim_core.sampling import thin_rows
from sim_core.scenario import Scenario
from sim_core.simulate import Simulation

STORE_EVERY_S = 0.5  # wall seconds between chunks sent for storage
STORE_MAX_ROWS = 8192
#: at high speeds a frames message is thinned evenly to this many rows (the newest kept):
#: about 2 x frame_rate messages a second of at most this many rows bound the server's
#: streaming work per run, however fast the run computes; storage gets every row
MAX_ROWS_PER_MESSAGE = 512
#: frames messages a run sends per wall second at most (each a batch of rows)
MAX_MESSAGES_PER_S = 30.0
#: a paced run this far behind its clock re-anchors it (s): it plays on from now
REANCHOR_AFTER_S = 1.0
#: frames released this late (s) say ``busy``: the worker could not keep the run's speed
BUSY_LATENESS_S = 0.25
#: how long a run stays ``busy`` after it was last late or re-anchored (s)
BUSY_HOLD_S = 2.0
#: wall seconds between Load reports
LOAD_EVERY_S = 0.5
#: the longest slice "max" runs get before the paced runs are looked at again (s)
MAX_SLICE_S = 0.005
#: the costliest accepted step of any method measured (BDF with its Newton solves, LU and
#: Jacobian: about 10 us, ``python -m auv_ppc.bench.sim``), used to turn a chunk's CPU budget
#: into the integrator's step budget
STEP_COST_BOUND_S = 10e-6


def main(conn: Connection, warmup: bool = True, nice: int = 0) -> None:
    """Process entry point; ``nice``: how much lower this worker's CPU priority is than the
    server's (see ``Settings.worker_nice``)."""
    if nice > 0:
        try:
            os.nice(nice)
        except OSError:  # pragma: no cover - a platform without priorities
            pass
    # Ctrl-C in a terminal reaches the whole process group: the server decides when we stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    t0 = time.perf_counter()
    inherited = compiled_in_memory()
    if warmup:
        warm_up()
    freeze_heap(collect=False)  # its imports and compiled code live as long as it (server.heap)
    try:
        conn.send(Ready(os.getpid(), time.perf_counter() - t0, inherited))
        Host(conn).serve()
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


_PIPE_GONE = (BrokenPipeError, EOFError, ConnectionResetError)


class Host:
    """The runs of one worker and the loop that interleaves their chunks."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self.runs: dict[str, Run] = {}
        self.exiting = False
        self.last_load = 0.0
        self.load_due = False  # a run has done its first chunk: report its cost soon

    # --- the loop ---------------------------------------------------------------------

    def serve(self) -> None:
        while True:
            self.receive()
            if self.exiting and not self.runs:
                return
            now = time.monotonic()
            wake = now + 1.0
            eligible: list[tuple[float, int, Run]] = []
            unpaced: list[Run] = []
            for run in list(self.runs.values()):
                run.housekeep(now)
                if run.ended:
                    del self.runs[run.run_id]
                    continue
                at = run.eligible_at()
                if at is None:
                    pass
                elif run.speed == "max":
                    unpaced.append(run)
                elif at <= now:
                    eligible.append((run.due_next(), id(run), run))
                else:
                    wake = min(wake, at)
                wake = min(wake, run.next_housekeeping())
            if now - self.last_load >= LOAD_EVERY_S or self.load_due:
                self.report_load(now)
            if eligible:
                heapq.heapify(eligible)
                while eligible:  # earliest deadline first; controls between chunks
                    _, _, run = heapq.heappop(eligible)
                    if run.run_id in self.runs and run.eligible_at() is not None:
                        run.step()
                    if self.conn.poll(0):
                        break
                continue
            if unpaced:
                self.max_slice(unpaced, min(wake, time.monotonic() + MAX_SLICE_S))
                continue
            self.conn.poll(max(0.0, wake - time.monotonic()))

    def max_slice(self, runs: list[Run], until: float) -> None:
        """Chunks of the "max" runs until ``until``: the one that has used least CPU first."""
        while runs and time.monotonic() < until:
            run = min(runs, key=lambda r: r.cpu_s)
            run.step()
            if run.eligible_at() is None:
                runs.remove(run)
            if self.conn.poll(0):
                return

    def receive(self) -> None:
        """Every message waiting in the pipe, applied to its run."""
        while self.conn.poll(0):
            msg = self.conn.recv()
            if isinstance(msg, Exit):
                self.exiting = True
                for run in self.runs.values():
                    run.stop("stopped")
            elif isinstance(msg, StartRun):
                if self.exiting:
                    continue
                run = Run(self, msg)
                self.runs[run.run_id] = run
                run.begin()
            elif isinstance(msg, StopRun):
                target = self.runs.get(msg.run_id)
                if target is not None:
                    target.stop("cancelled" if msg.why == "cancel" else "stopped")
            elif isinstance(msg, ControlRun):
                target = self.runs.get(msg.run_id)
                if target is not None:
                    target.control(msg)
            # a control for a run that has already ended: nothing to do

    def report_load(self, now: float) -> None:
        costs = {r.run_id: r.cost() for r in self.runs.values() if not r.ended and r.sim_s > 0}
        self.send(Load(time.process_time(), costs))
        self.last_load, self.load_due = now, False

    def send(self, msg: FromWorker) -> None:
        self.conn.send(msg)


class Run:
    """One run's simulation, frames, storage and clock inside a :class:`Host`."""

    def __init__(self, host: Host, start: StartRun):
        self.host = host
        self.run_id = start.run_id
        self.scenario_json = start.scenario_json
        self.speed: float | Literal["max"] = start.speed
        self.frame_rate = float(start.frame_rate)
        self.paused = start.paused
        self.budget_s = start.chunk_budget_s
        self.max_steps = max(1, int(start.chunk_budget_s / STEP_COST_BOUND_S))
        self.stop_status: Literal["cancelled", "stopped"] | None = None
        self.ended = False
        self.sim: Simulation | None = None
        self.events: list[dict[str, Any]] = []
        #: (due wall time, simulated time at the chunk's end, rows) computed, not yet released
        self.pending: list[tuple[float, float, np.ndarray]] = []
        self.store: list[np.ndarray] = []
        self.store_start = 0
        self.store_rows = 0
        self.last_store = time.monotonic()
        self.last_flush = 0.0
        self.next_k = 0
        self.sent_last_row = -1
        self.cpu_s = 0.0  # CPU its chunks, frames and storage took
        self.sim_s = 0.0  # simulated seconds those covered
        self.busy_until = 0.0
        self.wall0 = self.sim0 = 0.0
        self.stride = self.chunk_s = 1.0

    # --- what the host asks ---------------------------------------------------------------

    def eligible_at(self) -> float | None:
        """When its next chunk may be computed (None: not now: paused, ended or ending)."""
        sim = self.sim
        if self.ended or sim is None or sim.done or self.paused or self.stop_status is not None:
            return None
        if self.speed == "max":
            return 0.0
        return self.wall0 + (sim.t - self.sim0) / self.speed

    def due_next(self) -> float:
        """When the frames of its next chunk are due (paced runs)."""
        assert self.sim is not None and self.speed != "max"
        t_next = min(self.sim.scenario.duration, self.sim.t + self.chunk_s)
        return self.wall0 + (t_next - self.sim0) / self.speed

    def next_housekeeping(self) -> float:
        """When it next has frames to release or rows to store."""
        at = float("inf")
        if self.pending:
            at = max(self.pending[0][0], self.last_flush + self.flush_every)
        if self.store:
            at = min(at, self.last_store + STORE_EVERY_S)
        return at

    def cost(self) -> float:
        """CPU seconds per simulated second so far."""
        return self.cpu_s / self.sim_s if self.sim_s > 0 else 0.0

    @property
    def flush_every(self) -> float:
        # at most 2 x frame_rate messages per wall second, and at most MAX_MESSAGES_PER_S:
        # a run at 2x (60 frames a wall second) sends them in 30 messages, not 60, so a room
        # of runs costs the server half the messages for the same rows, each frame at most
        # 1 / MAX_MESSAGES_PER_S late for it
        return max(0.5 / self.frame_rate, 1.0 / MAX_MESSAGES_PER_S)

    # --- its life ---------------------------------------------------------------------------

    def begin(self) -> None:
        # its start-up (validation, allocation, row 0) is not counted in its cost: that is
        # CPU per simulated second, which a one-off would inflate at the first chunk
        try:
            sc = Scenario.model_validate_json(self.scenario_json)
            self.sim = sim = Simulation(sc)
            self.stride = sc.record_rate / self.frame_rate
            self.chunk_s = 1.0 / self.frame_rate
            # row 0: the initial state, released at once
            self._collect(0, sim.rows_recorded, time.monotonic())
            self._flush(all_rows=True)
            self._anchor()
        except _PIPE_GONE:
            raise
        except BaseException as exc:  # noqa: BLE001 - a run that raises ends only itself
            self._fail(exc)
            return
        if sim.done:  # refused at its start (a start outside a funnel)
            self._finish()

    def step(self) -> None:
        """Compute its next chunk."""
        sim = self.sim
        assert sim is not None
        c0 = time.process_time()
        t0 = sim.t
        try:
            a, b = sim.advance(self.chunk_s, max_steps=self.max_steps)
            used = time.process_time() - c0
            now = time.monotonic()
            due = now if self.speed == "max" else self.wall0 + (sim.t - self.sim0) / self.speed
            self._collect(a, b, due)
        except _PIPE_GONE:
            raise
        except BaseException as exc:  # noqa: BLE001 - a run that raises ends only itself
            self._fail(exc)
            return
        first = self.sim_s == 0
        self.cpu_s += time.process_time() - c0
        self.sim_s += sim.t - t0
        if first:
            self.host.load_due = True
        if sim.end_cause is EndCause.STEP_BUDGET or used > self.budget_s:
            self._over_budget(used)
            return
        if self.speed != "max" and now - due > REANCHOR_AFTER_S:
            self._anchor()  # far behind (a slow stretch, a busy worker): do not sprint after it
            self.busy_until = now + BUSY_HOLD_S
        if self.store_rows >= STORE_MAX_ROWS:
            self._store()
        if sim.done:
            self.housekeep(now)

    def housekeep(self, now: float) -> None:
        """Release the frames that are due, store what waits, end a run that is over."""
        if self.ended:
            return
        if self.pending and self.pending[0][0] <= now and now - self.last_flush >= self.flush_every:
            c0 = time.process_time()
            self._flush(now=now)
            self.cpu_s += time.process_time() - c0
        if self.store and now - self.last_store >= STORE_EVERY_S:
            self._store()
        sim = self.sim
        if self.stop_status is not None or (sim is not None and sim.done and not self.pending):
            self._finish()

    def stop(self, status: Literal["cancelled", "stopped"]) -> None:
        if self.stop_status is None:
            self.stop_status = status

    def control(self, msg: ControlRun) -> None:
        if not self.ended and self.sim is not None and self.stop_status is None:
            self._apply(msg.control_id, msg.kind, msg.payload)

    # --- frames and storage -------------------------------------------------------------

    def _table(self, a: int, b: int) -> np.ndarray:
        assert self.sim is not None
        return self.sim.table(a, b)

    def _collect(self, a: int, b: int, due: float) -> None:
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
            assert self.sim is not None
            self.pending.append((due, self.sim.t, table[idx]))
            self.sent_last_row = a + idx[-1]

    def _flush(self, now: float | None = None, all_rows: bool = False) -> None:
        """Release the pending rows that are due by ``now`` (all of them: ``all_rows``)."""
        if now is None:
            now = time.monotonic()
        if all_rows:
            out, self.pending = self.pending, []
        else:
            k = 0
            while k < len(self.pending) and self.pending[k][0] <= now:
                k += 1
            out, self.pending = self.pending[:k], self.pending[k:]
        if out:
            if self.speed != "max" and now - out[-1][0] > BUSY_LATENESS_S:
                self.busy_until = now + BUSY_HOLD_S
            parts = [rows for _, _, rows in out]
            rows = np.concatenate(parts) if len(parts) > 1 else parts[0]
            rows = thin_rows(rows, MAX_ROWS_PER_MESSAGE)
            assert self.sim is not None
            t_sim = out[-1][1] if self.pending else self.sim.t
            self.host.send(Frames(self.run_id, time.time(), t_sim, rows, busy=now < self.busy_until))
        self.last_flush = now

    def _store(self) -> None:
        if self.store:
            rows = np.concatenate(self.store)
            assert self.sim is not None
            t_sim = self.sim.t
            self.host.send(Chunk(self.run_id, self.store_start, rows, t_sim))
            self.store_start += len(rows)
            self.store, self.store_rows = [], 0
        self.last_store = time.monotonic()

    # --- endings ------------------------------------------------------------------------

    def _finish(self) -> None:
        sim = self.sim
        assert sim is not None
        self.ended = True
        n = sim.rows_recorded
        if n and self.sent_last_row != n - 1:  # the client always sees the final state
            self.pending.append((0.0, sim.t, self._table(n - 1, n)))
            self.sent_last_row = n - 1
        self._flush(all_rows=True)
        self._store()
        if self.stop_status is not None:
            cause = EndCause.CANCELLED if self.stop_status == "cancelled" else EndCause.INTERRUPTED
            self.host.send(Ended(self.run_id, self.stop_status, cause, None, sim.t, None, sim.stats()))
            return
        res = sim.result()
        status: Literal["finished", "diverged"] = "finished" if res.status == "finished" else "diverged"
        self.host.send(Ended(self.run_id, status, res.end_cause, res.reason, sim.t, res.metrics, sim.stats()))

    def _over_budget(self, used: float) -> None:
        sim = self.sim
        assert sim is not None
        self.ended = True
        self._flush(all_rows=True)
        self._store()
        reason = (
            f"stopped at t = {sim.t:.3f} s: one chunk of {self.chunk_s:.3g} simulated seconds "
            f"needed more than this server's chunk budget ({self.budget_s:g} s of CPU or "
            f"{self.max_steps} integrator steps; it took {used:.3g} s), which a worker shared with "
            "other runs cannot give; the scenario's gains or integrator settings make it too "
            "stiff or too finely stepped to simulate here (try it with `auv-ppc run`)."
        )
        self.host.send(Ended(self.run_id, "failed", EndCause.CHUNK_BUDGET, reason, sim.t, None, sim.stats()))

    def _fail(self, exc: BaseException) -> None:
        self.ended = True
        try:
            self._store()  # keep what was recorded
        except _PIPE_GONE:
            raise
        except Exception:  # pragma: no cover
            pass
        t = self.sim.t if self.sim is not None else 0.0
        self.host.send(
            Ended(
                self.run_id,
                "failed",
                EndCause.ERROR,
                f"the run failed inside its worker: {type(exc).__name__}: {exc}",
                t,
                None,
                {},
            )
        )

    # --- pacing and controls ------------------------------------------------------------

    def _anchor(self) -> None:
        assert self.sim is not None
        self.wall0 = time.monotonic()
        self.sim0 = self.sim.t

    def _apply(self, cid: int, kind: str, payload: Any) -> None:
        sim = self.sim
        assert sim is not None
        # the frames up to this boundary go out before the event that follows them
        self._flush(all_rows=True)
        event: dict[str, Any] = {"t": sim.t, "type": kind, "wall": time.time()}
        if kind == "set_gains":
            try:
                gains = sim.set_gains(**payload)
            except ValidationError as exc:  # refused, nothing changed
                self.host.send(Rejected(self.run_id, cid, describe(exc)))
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
            self.host.send(Rejected(self.run_id, cid, [f"unknown control {kind!r}"]))
            return
        self.events.append(event)
        self.host.send(Applied(self.run_id, cid, event))
