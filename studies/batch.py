"""Several studies at once on one engine: their samples share the engine's workers.

    with StudyStore(path) as store:
        ids = run_studies([study_a, study_b], store, LocalEngine(2))
        rows = study_rows(store, ids[0])

:func:`run_study` runs one study to its end before the next could start, so a study of one
long sample leaves every other worker idle; :func:`run_studies` feeds the samples of every
study to the engine together (each study's ``engine.map`` consumed by a thread of its own;
only this thread writes the store). Like :func:`run_study` it skips the samples stored
already, stores each as it arrives and marks each study ``finished`` or ``interrupted``.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

from sim_core.cache import code_digest
from studies.engines import Engine
from studies.spec import Study
from studies.store import StudyStore

#: called after each stored sample: (study id, index, values, kpis, samples stored, in all)
OnBatchSample = Callable[[str, int, dict[str, Any], dict[str, Any], int, int], None]

_DONE = object()


def run_studies(
    studies: Sequence[Study],
    store: StudyStore,
    engine: Engine,
    on_sample: OnBatchSample | None = None,
) -> list[str]:
    """Run the samples of ``studies`` not yet in ``store`` together; returns their ids, in order.

    A LocalEngine should be started (``engine.start()``) first, so that the studies share
    one pool. Results are the same as :func:`run_study` gives each study alone (a sample's
    KPIs depend on its spec and index only).
    """
    ids = [s.id for s in studies]
    todo: dict[str, tuple[Study, list[int]]] = {}
    for study in studies:
        store.create(study, code_digest())
        if study.id in todo:  # the same study twice: run once
            continue
        done = store.done(study.id)
        todo[study.id] = (study, [k for k in range(study.n_samples) if k not in done])
    total = sum(s.n_samples for s, _ in todo.values())
    stored = sum(store.count(sid) for sid in todo)
    results: queue.Queue[tuple[str, Any]] = queue.Queue()
    stop = threading.Event()

    def feed(sid: str, spec: str, indices: list[int]) -> None:
        try:
            it = engine.map(spec, indices)
            try:
                for result in it:
                    results.put((sid, result))
                    if stop.is_set():
                        break
            finally:
                close = getattr(it, "close", None)
                if close is not None:
                    close()
        except BaseException as exc:  # handed to the caller's thread
            results.put((sid, exc))
        finally:
            results.put((sid, _DONE))

    threads = [
        threading.Thread(target=feed, args=(sid, s.model_dump_json(), idx), daemon=True)
        for sid, (s, idx) in todo.items()
        if idx
    ]
    running = len(threads)
    for t in threads:
        t.start()
    try:
        while running:
            sid, item = results.get()
            if item is _DONE:
                running -= 1
                continue
            if isinstance(item, BaseException):
                raise item
            index, values, kpis = item
            if store.add(sid, index, values, kpis):
                stored += 1
            if on_sample is not None:
                on_sample(sid, index, values, kpis, stored, total)
    finally:
        stop.set()
        for sid, (study, _) in todo.items():
            store.set_status(sid, "finished" if store.count(sid) == study.n_samples else "interrupted")
    return ids


def study_rows(store: StudyStore, study_id: str) -> list[tuple[int, dict[str, Any], dict[str, Any]]]:
    """The stored (index, values, kpis) of a study, by index."""
    return list(store.samples(study_id))


__all__ = ["run_studies", "study_rows"]
