"""Running studies: engines agree bit for bit, a dead worker loses nothing, a study resumes,
and a sample re-run alone gives the KPIs the study stored."""

from __future__ import annotations

import os
import signal

import psutil
import pytest

from studies.engines import DaskEngine, LocalEngine, batch_size, batches, run_sample, run_samples
from studies.kpis import KPI_COLUMNS, reproducible, sample_kpis
from studies.runner import rerun_sample, run_study, summary, write_results_csv
from studies.spec import Study
from studies.store import StudyStore

pytestmark = pytest.mark.timeout(180)

#: 12 short samples: a grid over the current and a mass factor, a drawn yaw-inertia factor and
#: initial offset (5 s of demo-sinusoid: a few ms each, so the engines' own work dominates)
SPEC = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 5}},
    "axes": {
        "disturbance.speed": {"grid": [0.0, 0.3]},
        "vehicle.mass_scale.0": {"grid": [0.8, 1.0, 1.2]},
        "vehicle.mass_scale.2": {"uniform": [0.7, 1.3]},
        "initial.eta.1": {"normal": [2.0, 0.5]},
    },
    "samples": 2,
    "seed": 11,
}


@pytest.fixture(scope="module")
def study():
    return Study.model_validate(SPEC)


def _rows(store: StudyStore, sid: str) -> dict[int, tuple[dict, dict]]:
    return {k: (v, reproducible(kp)) for k, v, kp in store.samples(sid)}


@pytest.fixture(scope="module")
def local_run(study, tmp_path_factory):
    path = tmp_path_factory.mktemp("local") / "studies.sqlite3"
    seen: list[int] = []
    with StudyStore(path) as store:
        sid = run_study(study, store, LocalEngine(2), on_sample=lambda k, *_: seen.append(k))
        rows = _rows(store, sid)
        info = summary(store, sid)
    return sid, rows, info, seen, path


def test_the_local_pool_stores_every_sample_once(study, local_run):
    sid, rows, info, seen, _ = local_run
    assert sid == study.id
    assert sorted(seen) == list(range(12)) and sorted(rows) == list(range(12))
    assert info["status"] == "finished" and info["done"] == 12
    for k, (values, kpis) in rows.items():
        assert values == study.values(k)
        assert set(kpis) == {c for c in KPI_COLUMNS if "wall" not in c}
        assert kpis["end_cause"] in ("completed", "funnel_exit") and kpis["t_end"] > 0


def test_a_sample_rerun_alone_gives_the_stored_kpis(study, local_run):
    _, rows, *_ = local_run
    for k in (0, 7, 11):
        assert reproducible(sample_kpis(rerun_sample(study, k))) == rows[k][1]


def test_dask_gives_the_same_results_bit_for_bit(study, local_run, tmp_path):
    from distributed import Client, LocalCluster

    _, local_rows, *_ = local_run
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            engine = DaskEngine(client=client)
            assert engine.workers == 2
            with StudyStore(tmp_path / "studies.sqlite3") as store:
                sid = run_study(study, store, engine)
                dask_rows = _rows(store, sid)
    # floats compared with ==: the same bits (JSON keeps a float's shortest repr exactly)
    assert dask_rows == local_rows


class _Meter:
    """A studies.engines.Meter that records: its check raises Spent once ``budget_s`` is
    charged (None: never)."""

    def __init__(self, budget_s: float | None = None):
        self.budget_s, self.checks, self.charges = budget_s, 0, []

    def check(self) -> None:
        self.checks += 1
        if self.budget_s is not None and sum(self.charges) >= self.budget_s:
            raise Spent(f"{sum(self.charges):.3f} s charged")

    def charge(self, seconds: float) -> None:
        self.charges.append(seconds)


class Spent(Exception):
    pass


def test_a_dask_study_is_charged_its_tasks_time_and_stops_when_its_budget_is_spent(study, tmp_path):
    """On a cluster a study asks no turn, but its client's budget still counts: each task is
    checked before it is submitted and charged its samples' wall time once in; a spent
    budget ends the map with the meter's error, its samples so far stored."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            meter = _Meter()
            engine = DaskEngine(client=client, max_batch=2, meter=meter)
            with StudyStore(tmp_path / "all.sqlite3") as store:
                run_study(study, store, engine)
            tasks = list(batches(range(study.n_samples), engine.workers, 2))
            assert meter.checks == len(meter.charges) == len(tasks)  # one check and charge a task
            assert all(c > 0 for c in meter.charges)
            spent = _Meter(budget_s=1e-9)  # spent by the first task in
            engine = DaskEngine(client=client, max_batch=2, meter=spent)
            with StudyStore(tmp_path / "spent.sqlite3") as store, pytest.raises(Spent):
                run_study(study, store, engine)
            # the first tasks were submitted on an empty budget; none after the first charge
            assert spent.checks == engine.IN_FLIGHT * engine.workers + 1


def _pool_workers() -> list[psutil.Process]:
    kids = psutil.Process().children(recursive=True)
    lines = [(p, " ".join(p.cmdline())) for p in kids]
    return [p for p, line in lines if "spawn_main" in line and "resource_tracker" not in line]


def test_a_killed_worker_loses_no_sample(tmp_path):
    # 40 samples of 60 s (tens of ms each): the pool is still busy when one worker is killed
    spec = {
        "base": {"preset": "demo-sinusoid", "set": {"duration": 60}},
        "axes": {"disturbance.speed": {"grid": [0.1, 0.2]}, "vehicle.mass_scale.2": {"uniform": [0.8, 1.2]}},
        "samples": 20,
        "seed": 3,
    }
    study = Study.model_validate(spec)
    engine = LocalEngine(2)
    seen: list[int] = []
    killed: list[int] = []

    def on_sample(k, values, kpis, stored, total):
        seen.append(k)
        if not killed:
            victim = _pool_workers()[0]
            os.kill(victim.pid, signal.SIGKILL)
            killed.append(victim.pid)

    with StudyStore(tmp_path / "studies.sqlite3") as store:
        sid = run_study(study, store, engine, on_sample=on_sample)
        rows = _rows(store, sid)
        assert store.info(sid)["status"] == "finished"
    assert killed and engine.restarts >= 1
    assert sorted(seen) == list(range(40))  # each delivered exactly once
    assert sorted(rows) == list(range(40))
    for k in (0, 39):
        assert rows[k][1] == reproducible(sample_kpis(rerun_sample(study, k)))


def test_a_killed_dask_worker_loses_no_sample(tmp_path):
    from distributed import Client, LocalCluster

    spec = {
        "base": {"preset": "demo-sinusoid", "set": {"duration": 60}},
        "axes": {"disturbance.speed": {"grid": [0.1, 0.2]}, "vehicle.mass_scale.2": {"uniform": [0.8, 1.2]}},
        "samples": 15,
        "seed": 3,
    }
    study = Study.model_validate(spec)
    seen: list[int] = []
    killed: list[int] = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            engine = DaskEngine(client=client)
            pids = list(client.run(os.getpid).values())

            def on_sample(k, values, kpis, stored, total):
                seen.append(k)
                if not killed:  # the nanny starts a new worker; the scheduler reruns its tasks
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])

            with StudyStore(tmp_path / "studies.sqlite3") as store:
                sid = run_study(study, store, engine, on_sample=on_sample)
                rows = _rows(store, sid)
                assert store.info(sid)["status"] == "finished"
            assert pids[0] not in client.run(os.getpid).values()  # it was replaced
    assert killed and sorted(seen) == list(range(30)) and sorted(rows) == list(range(30))
    assert rows[29][1] == reproducible(sample_kpis(rerun_sample(study, 29)))


class Stop(Exception):
    pass


def test_an_interrupted_study_resumes_with_the_missing_samples_only(study, local_run, tmp_path):
    path = tmp_path / "studies.sqlite3"

    def stop_after_5(k, values, kpis, stored, total):
        if stored == 5:
            raise Stop

    with StudyStore(path) as store:
        with pytest.raises(Stop):
            run_study(study, store, LocalEngine(2), on_sample=stop_after_5)
        first = set(_rows(store, study.id))
        assert len(first) == 5 and store.info(study.id)["status"] == "interrupted"
    # a new process's view: the same spec, read again, reopens the same study
    again: list[int] = []
    starts: list[tuple[str, int, int]] = []
    with StudyStore(path) as store:
        sid = run_study(
            Study.model_validate(SPEC),
            store,
            LocalEngine(2),
            on_sample=lambda k, *_: again.append(k),
            on_start=lambda *a: starts.append(a),
        )
        assert starts == [(study.id, 5, 12)]
        assert sorted(again) == sorted(set(range(12)) - first)
        assert _rows(store, sid) == local_run[1]  # and the whole is what one run gives
        assert store.info(sid)["status"] == "finished"
        n = write_results_csv(tmp_path / "results.csv", store, sid)
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert n == 12 and len(lines) == 13
    assert lines[0].split(",")[:8] == ["sample", *SPEC["axes"], "status", "end_cause", "held"]
    assert lines[0].split(",")[-1] == "wall_s"


# --- batches: several samples per task, the same results ---------------------------------


def test_batches_cover_every_index_once_in_order_and_shrink_towards_the_end():
    for n, workers in ((1000, 2), (40, 2), (12, 3), (7, 1), (1, 4), (0, 2)):
        got = list(batches(range(n), workers, max_batch=8))
        assert [k for b in got for k in b] == list(range(n))
        assert all(1 <= len(b) <= 8 for b in got)
        if n:
            assert len(got[-1]) == 1  # the last task is one sample: the workers end together
            assert [len(b) for b in got] == sorted((len(b) for b in got), reverse=True)
    assert [len(b) for b in batches(range(1000), 2, 8)][:3] == [8, 8, 8]  # the cap holds
    assert batch_size(100, 2, max_batch=1) == 1


def test_run_samples_gives_run_samples_results_in_its_order(study):
    js = study.model_dump_json()
    order = [5, 0, 11, 3]
    batched = run_samples(js, order)
    alone = [run_sample(js, k) for k in order]
    assert [r[0] for r in batched] == order
    # wall_s varies from run to run; everything else is the same bits
    assert [(k, v, reproducible(kp)) for k, v, kp in batched] == [
        (k, v, reproducible(kp)) for k, v, kp in alone
    ]


def test_batched_and_one_sample_tasks_store_the_same_rows(study, local_run, tmp_path):
    _, batched_rows, *_ = local_run  # the default: batches of up to 8
    with StudyStore(tmp_path / "studies.sqlite3") as store:
        sid = run_study(study, store, LocalEngine(2, max_batch=1))
        single_rows = _rows(store, sid)
    assert single_rows == batched_rows
