"""The study service: studies and tunes run in threads of their own, on engines of their own.

Shaped like the run service: :mod:`~server.studies.service` (``StudyService``, the one
typed API), :mod:`~server.studies.views` (``JobStatus`` and the views it returns),
:mod:`~server.studies.streams` (the typed messages of a study's or tune's stream and a
watcher's bounded queue), :mod:`~server.studies.jobs` (a live job, its thread, its engine)
and :mod:`~server.studies.store` (the server's tables, created and migrated once). The
names below are what the REST routes and the dashboard import.
"""

from server.studies.checks import ValuesRefused
from server.studies.jobs import STOP_TIMEOUT_S
from server.studies.service import RETRY_AFTER_S, StudyService
from server.studies.streams import (
    QUEUE_FACTOR,
    STREAM_KPIS,
    Final,
    Hello,
    JobSubscription,
    SampleStored,
    StreamError,
    StreamMessage,
    TrialDone,
)
from server.studies.views import (
    JobKind,
    JobStatus,
    StudiesPage,
    StudyCreated,
    StudyLinks,
    StudyResults,
    StudySummary,
    StudyView,
    TrialView,
    TuneCreated,
    TuneLinks,
    TunesPage,
    TuneView,
    held_text,
    held_words,
)

__all__ = [
    "QUEUE_FACTOR",
    "RETRY_AFTER_S",
    "STOP_TIMEOUT_S",
    "STREAM_KPIS",
    "Final",
    "Hello",
    "JobKind",
    "JobStatus",
    "JobSubscription",
    "SampleStored",
    "StreamError",
    "StreamMessage",
    "StudiesPage",
    "StudyCreated",
    "StudyLinks",
    "StudyResults",
    "StudyService",
    "StudySummary",
    "StudyView",
    "TrialDone",
    "TrialView",
    "TuneCreated",
    "TuneLinks",
    "TunesPage",
    "TuneView",
    "ValuesRefused",
    "held_text",
    "held_words",
]
