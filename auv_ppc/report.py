"""What ``auv-ppc reproduce`` and ``auv-ppc robustness`` share: a report made of studies.

Each report module has a ``plan`` function that builds its studies, writes their specs
beside the report, and says how the report is read back from the study store and rendered
(a :class:`Report`); :func:`run_report` does the rest the same way for both: the study
engine, the study database, every study run together (samples already stored are not run
again), the report file written.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, Protocol, TypeVar

from studies.batch import OnBatchSample
from studies.spec import Study
from studies.store import StudyStore

R = TypeVar("R")


@dataclass(frozen=True)
class Report(Generic[R]):
    """One report: its studies, and how its text comes from their stored results."""

    file_name: str  # the report's file, in the output directory
    studies: list[Study]
    on_sample: OnBatchSample  # each sample as it is stored (the report's progress lines)
    read: Callable[[StudyStore], R]  # the results, from the store once every study ran
    render: Callable[[R], str]  # the report's text (and its figures), the store closed


class Plan(Protocol[R]):
    """A report module's ``plan``: its studies for these options, their specs written to
    ``out_dir/specs``."""

    def __call__(
        self, out_dir: Path, quick: bool, duration: float | None, workers: int | None
    ) -> Report[R]: ...


def run_report(
    plan: Plan[R],
    out_dir: Path,
    quick: bool = False,
    store_path: Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    duration: float | None = None,
) -> int:
    """Plan the report into ``out_dir``, run its studies on the engine of ``workers`` or
    ``scheduler`` into the study database at ``store_path`` (default: ``out_dir``'s
    studies.sqlite3), and write it; ``duration`` shortens every run (the tests' few seconds).
    """
    from studies.batch import run_studies
    from studies.engines import engine_for

    out_dir.mkdir(parents=True, exist_ok=True)
    report = plan(out_dir, quick, duration, workers)
    engine = engine_for(workers, scheduler)
    with StudyStore(store_path or out_dir / "studies.sqlite3") as store:
        engine.start()
        try:
            run_studies(report.studies, store, engine, on_sample=report.on_sample)
        finally:
            engine.close()
        results = report.read(store)
    path = out_dir / report.file_name
    path.write_text(report.render(results))
    print(f"wrote {path}")
    return 0
