"""Running a study: skip what is stored, run the rest on an engine, store each as it arrives.

    with StudyStore(path) as store:
        study_id = run_study(study, store, LocalEngine(), on_sample=print)

A study that stops half way (an exception in ``on_sample``, Ctrl-C, a crash) is marked
``interrupted`` and keeps every sample stored; :func:`run_study` on the same spec (or on
``store.study(id)``) computes only the samples that are missing.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim_core.cache import code_digest
from sim_core.simulate import Result, simulate_chunked
from studies.engines import Engine
from studies.kpis import KPI_COLUMNS, summarise
from studies.points import PointSet
from studies.spec import Study
from studies.store import StudyStore

#: called after each stored sample: (index, values, kpis, samples stored, samples in all)
OnSample = Callable[[int, dict[str, Any], dict[str, Any], int, int], None]


def run_study(
    study: Study | PointSet,
    store: StudyStore,
    engine: Engine,
    on_sample: OnSample | None = None,
    on_start: Callable[[str, int, int], None] | None = None,
) -> str:
    """Run the samples of ``study`` not yet in ``store``; returns the study id.

    ``on_start(study_id, stored, total)`` is called once, before the first sample runs.
    ``study`` may be a PointSet (a Sobol design, :mod:`studies.points`), in a store of its own.
    """
    sid = study.id
    store.create(study, code_digest())
    done = store.done(sid)
    total = study.n_samples
    if on_start is not None:
        on_start(sid, len(done), total)
    todo = [k for k in range(total) if k not in done]
    stored = len(done)
    spec = study.model_dump_json()
    status = "interrupted"
    try:
        for index, values, kpis in engine.map(spec, todo):
            if store.add(sid, index, values, kpis):
                stored += 1
            if on_sample is not None:
                on_sample(index, values, kpis, stored, total)
        status = "finished" if store.count(sid) == total else "interrupted"
    except BaseException:
        status = "interrupted"
        raise
    finally:
        store.set_status(sid, status)
    return sid


def summary(store: StudyStore, study_id: str) -> dict[str, Any]:
    """The study's record (without its spec), and the summary of its stored samples."""
    info = store.info(study_id)
    study = Study.model_validate_json(info.pop("spec"))
    info["axes"] = study.columns
    info["code_matches"] = info["code"] == code_digest()
    info.update(summarise(kp for _, _, kp in store.samples(study_id)))
    return info


def rerun_sample(study: Study, index: int) -> Result:
    """Sample ``index`` simulated again in this process: its full series (not stored)."""
    return simulate_chunked(study.scenario(index))


def results_header(study: Study) -> list[str]:
    """results.csv's columns: ``sample``, the axes (and drawn seeds), then the KPIs."""
    return ["sample", *study.columns, *KPI_COLUMNS]


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    if isinstance(v, list | dict):
        return json.dumps(v)
    return v


def write_results_csv(path: str | Path, store: StudyStore, study_id: str) -> int:
    """One row per stored sample, by index; returns the number of rows (streamed from the
    database: memory does not grow with the sample count)."""
    study = store.study(study_id)
    header = results_header(study)
    n = 0
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for index, values, kpis in store.samples(study_id):
            w.writerow(
                [
                    index,
                    *(_cell(values.get(c)) for c in study.columns),
                    *(_cell(kpis.get(c)) for c in KPI_COLUMNS),
                ]
            )
            n += 1
    return n
