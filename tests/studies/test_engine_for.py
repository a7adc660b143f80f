"""The one place a command chooses its engine (studies.engines.engine_for), and the start and
close both engines have, so no caller asks which one it holds."""

from __future__ import annotations

import os

import pytest

import studies.engines as engines
from studies.engines import DaskEngine, LocalEngine, cpu_count, engine_for
from studies.runner import run_study
from studies.spec import Study
from studies.store import StudyStore

pytestmark = pytest.mark.timeout(180)

#: 2 samples of 3 s of demo-sinusoid: a few ms each
SPEC = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 3}},
    "axes": {"disturbance.speed": {"grid": [0.0, 0.2]}},
    "samples": 1,
    "seed": 3,
}


class _FakeDask:
    """Stands in for DaskEngine: records how it was made, connects to nothing."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args, self.kwargs = args, kwargs


@pytest.mark.parametrize("scheduler", [None, ""])
def test_without_a_scheduler_it_is_the_local_pool_of_the_given_size(scheduler, monkeypatch):
    monkeypatch.setattr(engines, "DaskEngine", _FakeDask)  # were Dask chosen, this would show it
    engine = engine_for(3, scheduler)
    assert type(engine) is LocalEngine and engine.workers == 3


def test_a_named_scheduler_is_a_dask_engine_on_it_and_the_count_is_the_clusters(monkeypatch):
    monkeypatch.setattr(engines, "DaskEngine", _FakeDask)
    engine = engine_for(3, "tcp://10.0.0.7:8786")
    assert isinstance(engine, _FakeDask)
    # no workers passed (a cluster's size is its own), and no meter asked for
    assert engine.args == ("tcp://10.0.0.7:8786",) and engine.kwargs == {"meter": None}


@pytest.mark.parametrize(("workers", "expected"), [(None, cpu_count()), (0, cpu_count()), (1, 1), (-2, 1)])
def test_worker_counts_follow_local_engine_none_or_0_is_one_per_cpu_below_1_is_1(workers, expected):
    """LocalEngine raises no error for a bad count: it takes None and 0 for "one per CPU" and
    makes a negative count 1. engine_for keeps that (the CLI's --workers reaches it as is)."""
    assert engine_for(workers).workers == expected == LocalEngine(workers).workers


def test_the_local_engine_starts_one_pool_for_every_map_and_close_ends_it(tmp_path):
    study = Study.model_validate(SPEC)
    engine = engine_for(1)
    engine.start()
    try:
        assert isinstance(engine, LocalEngine)
        pool = engine._kept
        assert pool is not None  # started: the pool is up before the first map
        engine.start()  # a second start keeps that pool
        assert engine._kept is pool
        with StudyStore(tmp_path / "studies.sqlite3") as store:
            sid = run_study(study, store, engine)
            assert store.count(sid) == 2
        assert engine._kept is pool  # the study ran on it, and it is still there
    finally:
        engine.close()
    assert engine._kept is None
    engine.close()  # closing again (or a never started engine) does nothing


def test_the_dask_engine_has_a_start_that_changes_nothing_and_runs_the_study(tmp_path):
    from distributed import LocalCluster

    study = Study.model_validate(SPEC)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        engine = engine_for(4, cluster.scheduler_address)
        assert isinstance(engine, DaskEngine) and engine.workers == 1  # the cluster's size, not 4
        try:
            engine.start()
            assert engine.client.status == "running" and engine.workers == 1
            with StudyStore(tmp_path / "studies.sqlite3") as store:
                sid = run_study(study, store, engine)
                assert store.count(sid) == 2
        finally:
            engine.close()
        assert engine.client.status == "closed"  # it made its client, so it closed it


def test_terminate_stops_a_map_under_way_and_reap_waits_for_every_worker(tmp_path):
    """The service's cancel: terminate() from another thread stops the workers the engine
    knows from their own report (no executor internals), the map raises EngineStopped instead
    of making a new pool, and after reap() none of those processes is left running."""
    import threading

    import psutil

    from studies.engines import EngineStopped

    long = {**SPEC, "base": {"preset": "demo-sinusoid", "set": {"duration": 200}}, "samples": 20}
    study = Study.model_validate(long)
    engine = LocalEngine(1)
    engine.start()
    pids = engine.worker_pids()
    assert len(pids) == 1 and all(psutil.Process(p).ppid() == os.getpid() for p in pids)
    got: list[int] = []
    stopped = threading.Event()

    def on_sample(k, *_):
        got.append(k)
        if len(got) == 1:
            threading.Thread(target=lambda: (engine.terminate(), stopped.set())).start()

    with StudyStore(tmp_path / "studies.sqlite3") as store, pytest.raises(EngineStopped):
        run_study(study, store, engine, on_sample=on_sample)
    assert stopped.wait(10) and len(got) < study.n_samples
    engine.close()
    engine.reap(30)
    for pid in pids:
        assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    with pytest.raises(EngineStopped):  # a terminated engine runs nothing more
        list(engine.map(study.model_dump_json(), [0]))


class _Submitted(Exception):
    """Raised by the fake client's submit: the test needs the task's key, not its result."""


class _KeyClient:
    """Just enough of distributed.Client for DaskEngine to connect and submit a first task."""

    def __init__(self) -> None:
        self.keys: list[str] = []

    def nthreads(self) -> dict[str, int]:
        return {"tcp://worker": 1}

    def run(self, fn):
        return {"tcp://worker": fn()} if fn is engines.code_digest else {}

    def submit(self, *args, key: str, **kwargs):
        self.keys.append(key)
        raise _Submitted


def test_maps_started_in_the_same_nanosecond_submit_tasks_of_their_own_keys(monkeypatch):
    # concurrent maps (run_studies' threads, study worst's points) each start at sample 0: a
    # key made of the clock alone gave two of them one task, and one map the other's results
    client = _KeyClient()
    engine = DaskEngine(client=client)
    monkeypatch.setattr(engines.time, "time_ns", lambda: 1_700_000_000_000_000_000)
    base = {"preset": "demo-sinusoid", "set": {"duration": 1}}
    spec = Study.model_validate({"base": base}).model_dump_json()
    for _ in range(2):
        with pytest.raises(_Submitted):
            next(engine.map(spec, [0]))
    assert len(client.keys) == 2 and client.keys[0] != client.keys[1]
