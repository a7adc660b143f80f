"""studies: sweeps and Monte Carlo studies over Scenarios, on a local pool or a Dask cluster.

A layer above ``sim_core`` (which it imports alone) and below ``server``: it may start
processes, talk to a Dask scheduler and write its SQLite store, which the core may not.

    from studies import LocalEngine, StudyStore, load_study, run_study

    study = load_study(open("spec.json").read())      # checked like a Scenario
    with StudyStore("studies.sqlite3") as store:
        sid = run_study(study, store, LocalEngine())   # resumes if run before
"""

from studies.engines import DaskEngine, LocalEngine, run_sample
from studies.kpis import KPI_COLUMNS, summarise, wilson
from studies.runner import rerun_sample, run_study, summary, write_results_csv
from studies.spec import Study, load_study
from studies.store import StudyStore, UnknownStudy

__all__ = [
    "KPI_COLUMNS",
    "DaskEngine",
    "LocalEngine",
    "Study",
    "StudyStore",
    "UnknownStudy",
    "load_study",
    "rerun_sample",
    "run_sample",
    "run_study",
    "summarise",
    "summary",
    "wilson",
    "write_results_csv",
]
