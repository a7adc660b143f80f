"""Where samples run: a local process pool (the default) or an existing Dask cluster.

Both run the same task, :func:`run_sample` (the study's JSON and a sample index in; the
index, its values and its KPIs out), so their results are the same bit for bit: a sample's
Scenario comes from the spec and the index alone, and a run is deterministic. Both yield
results as they finish, in any order, keeping a bounded number of samples in flight (memory
does not grow with the sample count), and both retry the samples of a worker that died:

* :class:`LocalEngine`: a ``ProcessPoolExecutor`` (spawned workers that load the compiled
  simulation first). When a worker dies the pool is broken: a new pool is made and the
  samples that had not come back are submitted again. A sample in flight at ``MAX_BREAKS``
  breaks of the pool in a row fails the study (it is likely what kills the worker).
* :class:`DaskEngine`: ``distributed.Client(address)``; the scheduler reschedules the tasks
  of a lost worker (up to its ``allowed-failures``), and ``retries`` covers a task that
  raised. The cluster's workers need this package (auv-ppc) importable.
"""

from __future__ import annotations

import functools
import itertools
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from pydantic import ValidationError

from sim_core._jit import _sources_digest as code_digest  # the compile cache's key
from sim_core.simulate import simulate_chunked, warm_up
from studies.kpis import invalid_kpis, sample_kpis
from studies.spec import Study, _reason

#: one result: (sample index, its values by dotted path, its KPIs)
SampleResult = tuple[int, dict[str, Any], dict[str, Any]]
#: the environment variable that names a Dask scheduler (as ``--scheduler`` does)
SCHEDULER_ENV = "AUV_PPC_DASK_SCHEDULER"


@functools.lru_cache(maxsize=4)
def _study(spec_json: str) -> Study:
    return Study.model_validate_json(spec_json)


def run_sample(spec_json: str, index: int) -> SampleResult:
    """Simulate sample ``index`` of the study ``spec_json`` (in `auv-ppc run`'s chunks): the
    task every engine runs."""
    study = _study(spec_json)
    values = study.values(index)
    try:
        scenario = study.scenario(index)
    except (ValueError, ValidationError) as exc:  # ValidationError is a ValueError: both named
        return index, values, invalid_kpis(_reason(exc))
    return index, values, sample_kpis(simulate_chunked(scenario))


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


def _init_worker() -> None:
    # Ctrl-C is the parent's to handle (it stops the study); the compiled simulation is
    # loaded before the first sample, so no sample's wall time includes it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm_up()


def _ready() -> int:
    time.sleep(0.1)  # long enough that each of the first tasks takes a worker of its own
    return os.getpid()


class LocalEngine:
    """A pool of ``workers`` processes on this machine (default: one per CPU).

    :meth:`map` starts a pool of its own and ends it when done, unless :meth:`start` started
    one first (every worker up and its simulation loaded), which then serves every
    :meth:`map` until :meth:`close`.
    """

    MAX_BREAKS = 3  # pool breaks a sample may be in flight at before the study fails
    IN_FLIGHT = 4  # samples submitted per worker ahead of the results

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers or cpu_count())
        self.restarts = 0  # pools replaced after a worker died (over this engine's life)
        self._kept: ProcessPoolExecutor | None = None

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
        )

    def start(self) -> None:
        """Start the pool now, every worker ready, and keep it for every :meth:`map`."""
        if self._kept is None:
            self._kept = self._pool()
            wait([self._kept.submit(_ready) for _ in range(self.workers)])

    def close(self) -> None:
        if self._kept is not None:
            self._kept.shutdown(wait=True, cancel_futures=True)
            self._kept = None

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]:
        pending = deque(indices)
        breaks: dict[int, int] = {}
        inflight: dict[Future[SampleResult], int] = {}
        pool = self._kept or self._pool()
        try:
            while pending or inflight:
                while pending and len(inflight) < self.IN_FLIGHT * self.workers:
                    k = pending.popleft()
                    inflight[pool.submit(run_sample, spec_json, k)] = k
                finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
                lost: list[int] = []
                for fut in finished:
                    k = inflight.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        lost.append(k)
                        continue
                    yield result
                if lost:  # a worker died: every sample not back is resubmitted to a new pool
                    lost += inflight.values()
                    inflight.clear()
                    for k in lost:
                        breaks[k] = breaks.get(k, 0) + 1
                    bad = sorted(k for k in lost if breaks[k] >= self.MAX_BREAKS)
                    if bad:
                        raise RuntimeError(f"samples {bad} were in flight at {self.MAX_BREAKS} worker deaths")
                    pending.extendleft(sorted(lost, reverse=True))
                    pool.shutdown(wait=False, cancel_futures=True)
                    pool = self._pool()
                    if self._kept is not None:
                        self._kept = pool
                    self.restarts += 1
        finally:
            if inflight:  # stopped early (an error, Ctrl-C, the caller closed this iterator)
                _terminate(pool)  # else the interpreter's exit would wait for running samples
                if pool is self._kept:
                    self._kept = None
            if pool is not self._kept:
                pool.shutdown(wait=False, cancel_futures=True)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers now (SIGTERM), abandoning what they run. The executor has no
    public way before Python 3.14 (``terminate_workers``); its process table is read here."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            proc.terminate()
        except (OSError, ValueError):  # already gone, or closed
            pass


class DaskEngine:
    """Samples as tasks on the Dask cluster whose scheduler is at ``address``
    (``tcp://HOST:PORT``), or on an existing ``distributed.Client``."""

    IN_FLIGHT = 4  # tasks submitted per worker thread ahead of the results

    def __init__(self, address: str | None = None, client: Any = None, retries: int = 3) -> None:
        from distributed import Client

        if client is None and not address:
            raise ValueError(f"a scheduler address (tcp://HOST:PORT) or {SCHEDULER_ENV} is needed")
        self._own = client is None
        self.client = client if client is not None else Client(address, timeout=30)
        self.retries = retries
        threads = self.client.nthreads()
        self.workers = max(1, sum(threads.values()))
        # the same simulation everywhere, or the results would not be this study's
        ours = code_digest()
        theirs = self.client.run(code_digest)
        other = sorted(w for w, d in theirs.items() if d != ours)
        if other:
            raise RuntimeError(f"Dask workers {other} run another version of sim_core than this one ({ours})")
        self.client.run(warm_up)  # every worker loads the compiled simulation first

    def close(self) -> None:
        if self._own:
            self.client.close()

    def map(self, spec_json: str, indices: Iterable[int]) -> Iterator[SampleResult]:
        from distributed import as_completed

        todo = iter(indices)
        tag = f"{time.time_ns():x}"  # keys unique to this map, so no stale result is reused
        outstanding: set[Any] = set()

        def submit(k: int) -> Any:
            fut = self.client.submit(
                run_sample, spec_json, k, key=f"auv-ppc-sample-{tag}-{k}", pure=False, retries=self.retries
            )
            outstanding.add(fut)
            return fut

        for k in itertools.islice(todo, self.IN_FLIGHT * self.workers):
            submit(k)
        ac = as_completed(list(outstanding))
        try:
            for fut in ac:
                result: SampleResult = fut.result()
                outstanding.discard(fut)
                fut.release()
                nxt = next(todo, None)
                if nxt is not None:
                    ac.add(submit(nxt))
                yield result
        finally:
            for fut in outstanding:
                fut.cancel()
