"""Where samples run: a local process pool (the default) or an existing Dask cluster.

Both run the same task, :func:`run_samples` (the study's JSON and a batch of sample
indices in; each index, its values and its KPIs out, in the batch's order), so their results
are the same bit for bit: a sample's Scenario comes from the spec and its index alone, and a
run is deterministic, whatever batch or process it runs in. A task runs a batch of up to
``max_batch`` samples (:func:`batches`: smaller batches towards the end, so the workers
finish together), which divides the per-task cost (a round trip through the pool's pipes or
the Dask scheduler) by the batch's size. Both yield results as they finish, in any order,
keeping a bounded number of tasks in flight (memory does not grow with the sample count), and
both retry the samples of a worker that died:

* :class:`LocalEngine`: a ``ProcessPoolExecutor`` (spawned workers that load the compiled
  simulation first). When a worker dies the pool is broken: a new pool is made and the
  samples that had not come back are submitted again. A sample in flight at ``MAX_BREAKS``
  breaks of the pool in a row fails the study (it is likely what kills the worker).
* :class:`DaskEngine`: ``distributed.Client(address)``; the scheduler reschedules the tasks
  of a lost worker (up to its ``allowed-failures``), and ``retries`` covers a task that
  raised. The cluster's workers need this package (auv-ppc) importable.

:func:`engine_for` is where a command chooses between them (``--scheduler``, ``--workers``);
either is started before its first map and closed after its last (:class:`OwnedEngine`).
Either can be stopped at once from another thread (:meth:`LocalEngine.terminate`: its
workers get SIGTERM; :meth:`DaskEngine.terminate`: its tasks are cancelled), and
:meth:`LocalEngine.reap` waits for its processes to end: the service's cancel and shutdown.

A stopped study (Ctrl-C, a crash) loses the samples of the tasks in flight: at most
``IN_FLIGHT x workers x max_batch`` samples, run again on resume.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Protocol

import psutil
from pydantic import ValidationError

from sim_core.cache import code_digest
from sim_core.simulate import simulate_chunked, warm_up
from studies.kpis import invalid_kpis, sample_kpis
from studies.points import PointSet
from studies.spec import Study, refusal_reason

#: one result: (sample index, its values by dotted path, its KPIs)
SampleResult = tuple[int, dict[str, Any], dict[str, Any]]
#: the environment variable that names a Dask scheduler (as ``--scheduler`` does)
SCHEDULER_ENV = "AUV_PPC_DASK_SCHEDULER"
#: most samples one task runs: a 250 s demo sample takes ~0.1 s of CPU, so a task of 8 is
#: under a second of work (a progress bar still moves), and a task's fixed cost (~1 ms in
#: the pool, several in Dask's scheduler and worker) is shared by 8
MAX_BATCH = 8
#: batches per worker ahead of the results in :func:`batches` (tail balancing)
BATCHES_PER_WORKER = 4


@functools.lru_cache(maxsize=4)
def _study(spec_json: str) -> Study | PointSet:
    if json.loads(spec_json).get("kind") == "points":  # a design given value by value
        return PointSet.model_validate_json(spec_json)
    return Study.model_validate_json(spec_json)


def run_sample(spec_json: str, index: int) -> SampleResult:
    """Simulate sample ``index`` of the study ``spec_json`` (in `auv-ppc run`'s chunks): the
    task every engine runs. ``spec_json`` is a Study's JSON, or a PointSet's
    (:mod:`studies.points`: a Sobol design's rows)."""
    study = _study(spec_json)
    values = study.values(index)
    try:
        scenario = study.scenario(index)
    except (ValueError, ValidationError) as exc:  # ValidationError is a ValueError: both named
        return index, values, invalid_kpis(refusal_reason(exc))
    return index, values, sample_kpis(simulate_chunked(scenario))


def run_samples(spec_json: str, indices: Sequence[int]) -> list[SampleResult]:
    """:func:`run_sample` for each of ``indices``, in their order: one task, several samples."""
    return [run_sample(spec_json, k) for k in indices]


def batch_size(remaining: int, workers: int, max_batch: int = MAX_BATCH) -> int:
    """The size of the next batch when ``remaining`` samples are left for ``workers``
    workers: a share of what is left (guided self-scheduling), between 1 and ``max_batch``,
    so the last tasks are single samples and no worker waits long for another at the end."""
    share = math.ceil(remaining / (BATCHES_PER_WORKER * max(1, workers)))
    return max(1, min(max_batch, share))


def batches(indices: Iterable[int], workers: int, max_batch: int = MAX_BATCH) -> Iterator[list[int]]:
    """``indices`` cut into consecutive batches of :func:`batch_size` (every index once, in
    order)."""
    pending = list(indices)
    i = 0
    while i < len(pending):
        n = batch_size(len(pending) - i, workers, max_batch)
        yield pending[i : i + n]
        i += n


def cpu_count() -> int:
    """CPUs this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class Engine(Protocol):
    """Runs samples and yields their results as they finish."""

    workers: int

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]: ...


class OwnedEngine(Engine, Protocol):
    """An engine its caller made and ends (what :func:`engine_for` gives): :meth:`start`
    readies it now rather than in the first map (a no-op where it is always ready), and
    :meth:`close`, after the last map, ends what it holds. Both engines have both.

    A caller that must stop at once (a service cancelling a study) calls :meth:`terminate`
    from any thread: the samples in flight are abandoned, and a :meth:`map` under way or
    after it raises :class:`EngineStopped`. :meth:`reap` waits for the processes of this
    machine the engine started (:meth:`worker_pids`) to end."""

    def start(self) -> None: ...

    def close(self) -> None: ...

    def terminate(self) -> None: ...

    def reap(self, timeout: float) -> None: ...

    def worker_pids(self) -> list[int]: ...


class EngineStopped(RuntimeError):
    """The engine was terminated: it runs nothing more."""


class Gate(Protocol):
    """Turns on workers shared with other engines (a server's studies, client by client): a
    :class:`LocalEngine` given one submits a batch only once :meth:`acquire` has given it a
    turn, and gives the turn back (:meth:`release`) when the batch is done.

    ``acquire(wait, stopped)``: True once a worker is this engine's for one batch; with
    ``wait`` false, False at once if none is; it raises :class:`EngineStopped` once
    ``stopped()`` is true, and may raise its own error to end the map (a spent budget).
    ``release(held_s)``: the batch held the turn ``held_s`` wall seconds (its worker's time).
    """

    def acquire(self, wait: bool, stopped: Callable[[], bool]) -> bool: ...

    def release(self, held_s: float) -> None: ...


def give_back(gate: Gate) -> Callable[[Future[Any]], None]:
    """A done callback for the work submitted in a turn of ``gate`` now: it gives the turn
    back, once, however the work ended, with the wall seconds it held it."""
    start = time.monotonic()
    return lambda _fut: gate.release(time.monotonic() - start)


class Meter(Protocol):
    """A budget of compute time a :class:`DaskEngine` draws on (a server's study, charged to
    its client), where the workers are the cluster's and no turn is asked: :meth:`check`
    before each task is submitted raises the meter's own error once the budget is spent
    (ending the map); :meth:`charge` is given each task's compute seconds (its samples'
    ``wall_s``) once its results are in."""

    def check(self) -> None: ...

    def charge(self, seconds: float) -> None: ...


def _init_worker(report: multiprocessing.connection.Connection | None = None) -> None:
    # Ctrl-C is the parent's to handle (it stops the study); the worker says who it is, so
    # the engine can stop it and wait for it (LocalEngine.terminate, reap); the compiled
    # simulation is loaded before the first sample, so no sample's wall time includes it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if report is not None:
        report.send(os.getpid())  # one small write: atomic on a pipe, no lock to leave held
    _init_worker_modules()


def _init_worker_modules() -> None:
    # run by reference to this module, so a worker imports it (and the spec and KPI code a
    # task unpickles) and loads the compiled simulation before the first task, not in it
    warm_up()


def _ready() -> int:
    time.sleep(0.1)  # long enough that each of the first tasks takes a worker of its own
    return os.getpid()


@dataclass
class _Pool:
    """A process pool of a :class:`LocalEngine` and its workers, as each reported its pid
    from its initializer over ``reports`` (the executor has no public list of them)."""

    executor: ProcessPoolExecutor
    reports: multiprocessing.connection.Connection  # the read end; the workers hold the other
    sender: multiprocessing.connection.Connection
    workers: dict[int, psutil.Process] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)  # one reader of the pipe at a time

    def processes(self) -> list[psutil.Process]:
        """Every worker that has reported so far (not yet reported: not yet running a task)."""
        with self.lock:
            with contextlib.suppress(OSError, EOFError):  # closed: what was recorded
                while self.reports.poll():
                    pid = self.reports.recv()
                    with contextlib.suppress(psutil.Error):
                        proc = psutil.Process(pid)
                        if proc.ppid() == os.getpid():  # this process's child, not a reused pid
                            self.workers[pid] = proc
            return list(self.workers.values())

    def terminate(self) -> None:
        """SIGTERM to every worker now, abandoning what they run (psutil checks that each is
        still the process that reported, so no reused pid is signalled)."""
        for proc in self.processes():
            with contextlib.suppress(psutil.Error):
                proc.terminate()

    def close(self) -> None:
        with self.lock:
            for conn in (self.reports, self.sender):
                conn.close()


def _ended(proc: psutil.Process) -> bool:
    """Gone, or a zombie (ended; the executor that started it reaps it)."""
    try:
        return bool(proc.status() == psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return True


class LocalEngine:
    """A pool of ``workers`` processes on this machine (default: one per CPU), each task a
    batch of up to ``max_batch`` samples.

    :meth:`map` starts a pool of its own and ends it when done, unless :meth:`start` started
    one first (every worker up and its simulation loaded), which then serves every
    :meth:`map` until :meth:`close`.

    Each worker reports its pid as it starts (a pipe handed to its initializer), so the
    engine knows its processes without reading the executor's internals: :meth:`terminate`
    (from any thread) stops them at once, and :meth:`reap` waits for them to end.
    """

    MAX_BREAKS = 3  # pool breaks a sample may be in flight at before the study fails
    IN_FLIGHT = 2  # tasks submitted per worker ahead of the results (one runs, one waits)

    def __init__(
        self, workers: int | None = None, max_batch: int = MAX_BATCH, gate: Gate | None = None
    ) -> None:
        self.workers = max(1, workers or cpu_count())
        self.max_batch = max(1, max_batch)
        self.gate = gate  # turns on workers shared with other engines (Gate), else none asked
        self.restarts = 0  # pools replaced after a worker died (over this engine's life)
        self._kept: ProcessPoolExecutor | None = None
        self._pools: list[_Pool] = []  # every pool whose workers may still be running
        self._lock = threading.Lock()  # _pools and _stopped, from the map's and other threads
        self._stopped = False

    def _new_pool(self) -> ProcessPoolExecutor:
        ctx = multiprocessing.get_context("spawn")
        reports, sender = ctx.Pipe(duplex=False)
        with self._lock:
            if self._stopped:
                reports.close()
                sender.close()
                raise EngineStopped("the engine was terminated")
            executor = ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=_init_worker, initargs=(sender,)
            )
            self._pools.append(_Pool(executor, reports, sender))
        return executor

    def _record(self, executor: ProcessPoolExecutor) -> _Pool | None:
        with self._lock:
            return next((p for p in self._pools if p.executor is executor), None)

    def _terminate_pool(self, executor: ProcessPoolExecutor) -> None:
        record = self._record(executor)
        if record is not None:
            record.terminate()

    def start(self) -> None:
        """Start the pool now, every worker ready, and keep it for every :meth:`map`."""
        if self._kept is None:
            self._kept = self._new_pool()
            wait([self._kept.submit(_ready) for _ in range(self.workers)])

    def close(self) -> None:
        """End the pool :meth:`start` started (without one, nothing to end)."""
        if self._kept is not None:
            self._kept.shutdown(wait=True, cancel_futures=True)
            self._kept = None

    def worker_pids(self) -> list[int]:
        """The pids of the workers this engine started that have reported (see the class)."""
        with self._lock:
            pools = list(self._pools)
        return [proc.pid for pool in pools for proc in pool.processes()]

    def terminate(self) -> None:
        """Stop now, from any thread: every worker gets SIGTERM (the samples in flight are
        lost), no new pool is made, and a :meth:`map` under way raises EngineStopped."""
        with self._lock:
            self._stopped = True
            pools = list(self._pools)
        for pool in pools:
            pool.executor.shutdown(wait=False, cancel_futures=True)
            pool.terminate()

    def reap(self, timeout: float) -> None:
        """Wait up to ``timeout`` seconds for every worker this engine started to end, then
        kill those left (and wait a little for them)."""
        with self._lock:
            pools = list(self._pools)
        procs = [proc for pool in pools for proc in pool.processes()]
        deadline = time.monotonic() + timeout
        while not all(_ended(p) for p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)
        for proc in procs:
            if not _ended(proc):
                with contextlib.suppress(psutil.Error):
                    proc.kill()
        deadline = time.monotonic() + 5.0
        while not all(_ended(p) for p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)
        with self._lock:
            for pool in pools:
                if pool.executor is not self._kept and pool in self._pools:
                    self._pools.remove(pool)
                    pool.close()

    def _is_stopped(self) -> bool:
        return self._stopped

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]:
        pending = deque(indices)
        breaks: dict[int, int] = {}
        inflight: dict[Future[list[SampleResult]], list[int]] = {}
        pool = self._kept or self._new_pool()
        try:
            while pending or inflight:
                while pending and len(inflight) < self.IN_FLIGHT * self.workers:
                    # with a gate, a batch goes only in its turn (waited for when none runs)
                    if self.gate is not None and not self.gate.acquire(not inflight, self._is_stopped):
                        break
                    n = batch_size(len(pending), self.workers, self.max_batch)
                    batch = [pending.popleft() for _ in range(n)]
                    try:
                        fut = pool.submit(run_samples, spec_json, batch)
                    except RuntimeError:  # shut down by terminate() (or broken: handled below)
                        if self.gate is not None:
                            self.gate.release(0.0)
                        pending.extendleft(reversed(batch))
                        if self._stopped:
                            raise EngineStopped("the engine was terminated") from None
                        raise
                    if self.gate is not None:
                        fut.add_done_callback(give_back(self.gate))
                    inflight[fut] = batch
                finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
                lost: list[int] = []
                for fut in finished:
                    batch = inflight.pop(fut)
                    try:
                        results = fut.result()
                    except (BrokenProcessPool, CancelledError):
                        if self._stopped:
                            raise EngineStopped("the engine was terminated") from None
                        lost += batch
                        continue
                    yield from results
                if lost:  # a worker died: every sample not back is resubmitted to a new pool
                    for batch in inflight.values():
                        lost += batch
                    inflight.clear()
                    for k in lost:
                        breaks[k] = breaks.get(k, 0) + 1
                    bad = sorted(k for k in lost if breaks[k] >= self.MAX_BREAKS)
                    if bad:
                        raise RuntimeError(f"samples {bad} were in flight at {self.MAX_BREAKS} worker deaths")
                    pending.extendleft(sorted(lost, reverse=True))
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._new_pool()
                    if self._kept is not None:
                        self._kept = pool
                    self.restarts += 1
        finally:
            if inflight:  # stopped early (an error, Ctrl-C, the caller closed this iterator)
                self._terminate_pool(pool)  # else the interpreter's exit would wait for running samples
                if pool is self._kept:
                    self._kept = None
            if pool is not self._kept:
                pool.shutdown(wait=False, cancel_futures=True)


class DaskEngine:
    """Samples as tasks of up to ``max_batch`` on the Dask cluster whose scheduler is at
    ``address`` (``tcp://HOST:PORT``), or on an existing ``distributed.Client``.

    Workers with one thread each (``--nthreads 1``, as many worker processes as cores) run
    the compiled simulation best: it holds the GIL. Their statistical profiler
    (``distributed.worker.profile.enabled``) costs ~4 % of a sample's CPU, and the default
    monitor intervals another ~3 % of a 2-core machine; they are the cluster's to set
    (``studies.bench.QUIET_DASK`` has the values the bench uses).
    """

    IN_FLIGHT = 2  # tasks submitted per worker thread ahead of the results

    def __init__(
        self,
        address: str | None = None,
        client: Any = None,
        retries: int = 3,
        max_batch: int = MAX_BATCH,
        meter: Meter | None = None,
    ) -> None:
        from distributed import Client

        self.meter = meter  # the compute time charged, and checked before each task (Meter)

        if client is None and not address:
            raise ValueError(f"a scheduler address (tcp://HOST:PORT) or {SCHEDULER_ENV} is needed")
        self._own = client is None
        self.client = client if client is not None else Client(address, timeout=30)
        self.retries = retries
        self.max_batch = max(1, max_batch)
        threads = self.client.nthreads()
        self.workers = max(1, sum(threads.values()))
        self._outstanding: set[Any] = set()  # the tasks of every map, to cancel on terminate
        self._lock = threading.Lock()
        self._stopped = False
        # the same simulation everywhere, or the results would not be this study's
        ours = code_digest()
        theirs = self.client.run(code_digest)
        other = sorted(w for w, d in theirs.items() if d != ours)
        if other:
            raise RuntimeError(f"Dask workers {other} run another version of sim_core than this one ({ours})")
        self.client.run(_init_worker_modules)  # every worker loads what a task needs first

    def start(self) -> None:
        """Nothing to start: the cluster is up, and every worker loaded the simulation when
        this engine connected (as :meth:`LocalEngine.start` does for its pool)."""

    def close(self) -> None:
        """Close the client this engine made (one it was given is its owner's to close)."""
        if self._own:
            self.client.close()

    def terminate(self) -> None:
        """Stop now, from any thread: the tasks in flight are cancelled on the cluster, and a
        :meth:`map` under way raises EngineStopped at its next result."""
        with self._lock:
            self._stopped = True
            outstanding = list(self._outstanding)
        for fut in outstanding:
            with contextlib.suppress(Exception):
                fut.cancel()

    def reap(self, timeout: float) -> None:
        """Nothing to wait for: the cluster's processes are its own, not this engine's."""

    def worker_pids(self) -> list[int]:
        """None: no process of this machine is this engine's."""
        return []

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]:
        from distributed import as_completed

        # keys unique to this map, so no stale result is reused and no map started beside it
        # (in the same nanosecond, or from another process on the cluster) shares its tasks
        tag = uuid.uuid4().hex
        todo = batches(indices, self.workers, self.max_batch)
        outstanding: set[Any] = set()

        def submit(batch: list[int]) -> Any:
            if self.meter is not None:
                self.meter.check()
            with self._lock:
                if self._stopped:
                    raise EngineStopped("the engine was terminated")
                fut = self.client.submit(
                    run_samples,
                    spec_json,
                    batch,
                    key=f"auv-ppc-samples-{tag}-{batch[0]}-{len(batch)}",
                    pure=False,
                    retries=self.retries,
                )
                outstanding.add(fut)
                self._outstanding.add(fut)
            return fut

        first = [submit(b) for _, b in zip(range(self.IN_FLIGHT * self.workers), todo)]
        ac = as_completed(first, with_results=True)
        try:
            for fut, results in ac:
                with self._lock:
                    outstanding.discard(fut)
                    self._outstanding.discard(fut)
                fut.release()
                if self._stopped:
                    raise EngineStopped("the engine was terminated")
                if self.meter is not None:
                    self.meter.charge(sum(float(kpis.get("wall_s") or 0.0) for _, _, kpis in results))
                nxt = next(todo, None)
                if nxt is not None:
                    ac.add(submit(nxt))
                yield from results
            if self._stopped:  # the cancelled tasks are not yielded
                raise EngineStopped("the engine was terminated")
        except GeneratorExit:
            raise
        except BaseException:  # distributed's CancelledError is not an Exception
            if self._stopped:  # a cancelled task's result raised
                raise EngineStopped("the engine was terminated") from None
            raise
        finally:
            with self._lock:
                left = list(outstanding)
                self._outstanding.difference_update(left)
            for fut in left:
                fut.cancel()


def engine_for(
    workers: int | None = None,
    scheduler: str | None = None,
    gate: Gate | None = None,
    meter: Meter | None = None,
) -> OwnedEngine:
    """The engine of a command: a :class:`DaskEngine` on the cluster of ``scheduler``
    (``tcp://HOST:PORT``) when one is named, else a :class:`LocalEngine` of ``workers``
    processes (``None`` or 0: one per CPU; a count below 1 is 1, as LocalEngine has it).

    ``workers`` does not apply to a cluster, whose size is its own. Connecting to the cluster
    raises OSError when no scheduler answers in time, RuntimeError when its workers run
    another version of the simulation (:class:`DaskEngine`). ``gate`` (a :class:`Gate`)
    shares the local workers' turns with other engines; a cluster shares its own, and
    ``meter`` (a :class:`Meter`) is charged its compute time instead.
    """
    if scheduler:
        return DaskEngine(scheduler, meter=meter)
    return LocalEngine(workers, gate=gate)
