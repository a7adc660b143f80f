"""The run service's typed boundary: what REST, the websocket and the dashboard all use.

``RunStatus`` and ``RunView`` are defined here once. Every method of
:class:`server.service.RunService` takes and returns these models; the REST layer returns
them as they are (plus the absolute websocket URL), the websocket's ``hello`` and final
``status`` messages carry the same fields, and the dashboard decides from the fields
(``status``, ``end_cause``, ``group_members``, ``links``), never from the sentence in
``reason``.
"""

from __future__ import annotations

from datetime import UTC, datetime
from enum import StrEnum
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, create_model

from sim_core.outcome import EndCause
from sim_core.scenario import Gains

__all__ = [
    "ControlKind",
    "ControlResult",
    "CreatedRun",
    "EndCause",
    "ErrorDetail",
    "EventView",
    "HealthView",
    "GainsUpdate",
    "Progress",
    "RunLinks",
    "RunOptions",
    "RunPage",
    "RunStatus",
    "RunView",
    "Speed",
    "StorageView",
    "clean_label",
    "run_links",
]


class RunStatus(StrEnum):
    """Where a run is in its life. The first three are live, the rest final."""

    QUEUED = "queued"
    RUNNING = "running"
    PAUSED = "paused"
    FINISHED = "finished"
    DIVERGED = "diverged"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"

    @property
    def live(self) -> bool:
        return self in LIVE_STATUSES


LIVE_STATUSES = frozenset({RunStatus.QUEUED, RunStatus.RUNNING, RunStatus.PAUSED})


class ControlKind(StrEnum):
    """What a client may ask of a live run."""

    SET_GAINS = "set_gains"
    PAUSE = "pause"
    RESUME = "resume"
    SPEED = "speed"


#: the longest id there can be (run and group ids are 16 hex characters); a longer one is
#: refused before any lookup, on REST paths and websocket paths alike
MAX_ID_LENGTH = 64

#: the longest label a run may be given (characters, after its spaces are tidied)
MAX_LABEL_LENGTH = 80

#: the fewest frames per simulated second a run may stream, Hz. A run advances in chunks of
#: 1 / frame_rate simulated seconds (controls apply between them), so a lower rate would let
#: a whole run be one chunk that nothing can pause or retune
MIN_FRAME_RATE = 1.0

#: a speed factor of simulated time over wall-clock time, or "max" (as fast as possible)
Speed = Annotated[float, Field(ge=0.1, le=1e6)] | Literal["max"]


class _In(BaseModel):
    # strict: a request's booleans and numbers are JSON's own, never read from strings
    # ("paused": "yes", "speed": true are refused, naming the field)
    model_config = ConfigDict(extra="forbid", strict=True)


class RunOptions(_In):
    """How a run streams (not part of the Scenario: they do not change its result)."""

    speed: Speed = Field(
        1.0, description='simulated seconds per wall-clock second, 0.1 .. max_speed, or "max" (unpaced)'
    )
    frame_rate: float | None = Field(
        None,
        ge=MIN_FRAME_RATE,
        le=1000,
        description=(
            f"streamed frames per simulated second, {MIN_FRAME_RATE:g} .. max_frame_rate (default: the "
            "server's frame_rate, 30 Hz); a run advances in chunks of 1 / frame_rate simulated seconds. "
            "The record grid is not changed: frames are a decimation of the recorded rows"
        ),
    )
    paused: bool = Field(False, description="start paused (send resume to go)")


def _partial_gains() -> type[BaseModel]:
    fields: dict[str, Any] = {}
    for name, f in Gains.model_fields.items():
        # numbers are JSON's own, never strings or booleans (strict per field: the vector
        # gains are tuples, which JSON sends as lists and strict mode would refuse)
        meta = [*f.metadata, Strict()] if f.annotation is float else list(f.metadata)
        ann = Annotated[tuple([f.annotation, *meta])] if meta else f.annotation
        fields[name] = (ann | None, Field(None, description=f.description))  # type: ignore[operator]
    return create_model(
        "GainsUpdate",
        __config__=ConfigDict(extra="forbid"),
        __doc__="Some gains to change (the rest stay); each bounded as in Gains.",
        **fields,
    )


if TYPE_CHECKING:  # the checker sees a model; at run time it is built from Gains' fields

    class GainsUpdate(BaseModel):
        pass
else:
    GainsUpdate = _partial_gains()


# --- out ----------------------------------------------------------------------------------


class EventView(BaseModel):
    """One entry of a run's event log: a control applied at a step boundary."""

    model_config = ConfigDict(extra="allow")

    t: float = Field(description="simulation time at which it was applied, s")
    type: ControlKind
    wall: datetime | None = Field(None, description="when it was applied (UTC)")
    changes: dict[str, Any] | None = Field(None, description="set_gains: the gains changed")
    gains: dict[str, Any] | None = Field(None, description="set_gains: all gains now in force")
    speed: Speed | None = Field(None, description="speed: the new speed")


class Progress(BaseModel):
    t: float = Field(description="simulated time reached, s")
    duration: float = Field(description="the scenario's duration, s")
    fraction: float = Field(ge=0, le=1)
    rows: int = Field(description="recorded rows stored so far")
    speed: Speed
    frame_rate: float
    paused: bool
    clients: int = Field(description="websocket clients watching now")


class QueueView(BaseModel):
    """Where a queued run stands: its place in line and when it should start."""

    position: int = Field(ge=1, description="its place in the queue: 1 starts next")
    wait_s: float | None = Field(
        description=(
            "seconds until it should start, from the live runs' ends and their costs (null: "
            "not known, e.g. behind runs that are paused or run as fast as possible)"
        )
    )


class RunLinks(BaseModel):
    """Where a run's resources are, relative to the service's root (built by run_links)."""

    self: str
    ws: str
    data_csv: str
    data_json: str


def run_links(run_id: str) -> RunLinks:
    """The one place a run's URLs are spelled."""
    base = f"/api/runs/{run_id}"
    return RunLinks(
        self=base, ws=f"/ws/runs/{run_id}", data_csv=f"{base}/data.csv", data_json=f"{base}/data.json"
    )


class RunView(BaseModel):
    """A run as every client of the service sees it."""

    id: str
    status: RunStatus
    end_cause: EndCause | None = Field(
        None,
        description="why it ended, machine-readable (null while live); decide from this, not from reason",
    )
    reason: str | None = Field(None, description="why it ended, as a sentence for people")
    created: datetime
    started: datetime | None = None
    finished: datetime | None = None
    name: str = Field(description="the scenario's name")
    label: str | None = Field(
        None, description="a name of the person's own for the run, given by a rename (null until then)"
    )
    law: str = Field(description="controller law: ppc (paper) or com (comparison)")
    group: str | None = Field(
        None, description="the id of the runs started together with it (a compare pair)"
    )
    group_members: list[str] = Field(
        default_factory=list,
        description="the ids of every run of its group, this one included, in the order they were started",
    )
    scenario: dict[str, Any] = Field(description="the Scenario JSON the run was started with")
    metrics: dict[str, float | None] | None = None
    progress: Progress
    queue: QueueView | None = Field(None, description="while it is queued: its place and wait")
    events: list[EventView] = Field(default_factory=list)
    links: RunLinks

    @property
    def live(self) -> bool:
        return self.status.live


class CreatedRun(RunView):
    """A run as its creator gets it, once: its view and its control token.

    Only :meth:`server.service.RunService.create` (and ``create_group``) return it; every
    other read of a run is a plain :class:`RunView`, without the token (the service keeps
    only its hash)."""

    control_token: str = Field(
        description=(
            "the run's control token (a compare pair shares one): send it as X-Run-Token "
            "(REST) or ?run_token= (websocket) to pause, resume, retune, change speed, cancel "
            "or delete it; it is shown only here"
        )
    )

    def view(self) -> RunView:
        """The same run without its token."""
        return RunView(**{k: v for k, v in self if k != "control_token"})


class RunPage(BaseModel):
    data: list[RunView]
    count: int = Field(description="runs stored in total")
    offset: int
    limit: int


class ControlResult(BaseModel):
    run_id: str
    status: RunStatus
    applied: bool = Field(description="the worker has applied it (else it will at its next step)")
    event: EventView | None = None


class WorkersView(BaseModel):
    size: int = Field(description="worker processes the service keeps")
    alive: int = Field(description="processes running (warming up, ready or busy)")
    ready: int = Field(description="warm (compiled, sent their Ready message) and alive; busy ones count")
    busy: int = Field(description="serving a run")
    ready_after_s: float | None = Field(
        None,
        description=(
            "seconds from the service's start until every worker was first ready; "
            "null while the first warm-up lasts"
        ),
    )


class LoadView(BaseModel):
    """The CPU the workers' live runs commit, which runs are admitted by."""

    committed: float = Field(
        description=(
            "cores the paced live runs commit (speed x CPU per simulated s; a run sped up past "
            "the speed it was created with commits that speed's)"
        )
    )
    limit: float = Field(description="cores they may commit: workers x worker_load_limit")
    used: float | None = Field(description="cores the workers used lately, measured (null before it is)")
    hosted: int = Field(description="runs the workers hold (live, or ending)")
    per_worker: int = Field(description="runs one worker hosts at most (max_runs_per_worker)")


class RunsCount(BaseModel):
    active: int = Field(description="running or paused")
    queued: int


class StorageView(BaseModel):
    """The run database on disk, and the quota its pages in use are held to."""

    database_bytes: int = Field(description="size of the database file (runs.sqlite3)")
    wal_bytes: int = Field(description="size of its write-ahead log (runs.sqlite3-wal)")
    used_bytes: int = Field(description="the database's pages in use: what the storage quota counts")
    study_bytes: int = Field(
        0, description="the study store's pages in use (studies.sqlite3): the quota counts them too"
    )
    quota_bytes: int = Field(description="the storage quota (max_storage_mb)")
    policy: Literal["refuse", "retire"] = Field(
        description="at the quota: refuse new runs (507), or retire the oldest ended runs"
    )
    free_bytes: int | None = Field(
        description="free space of the data directory's file system (null if it cannot be read)"
    )


class HealthView(BaseModel):
    status: Literal["starting", "ok", "degraded", "damaged"] = Field(
        description=(
            "starting: the workers are warming up after the start (runs queue until one is "
            "ready); ok: every worker is ready; degraded: a worker died and its replacement "
            "is not ready yet; damaged: a read found the database file damaged (see "
            "storage_problem): stop the server and move the file aside"
        )
    )
    storage_problem: str | None = Field(
        None, description="what is wrong with the database file and what to do, once a read found it damaged"
    )
    ready: bool = Field(description="every worker is ready: a run starts without waiting for a warm-up")
    version: str
    protocol: int = Field(description="websocket protocol version")
    workers: WorkersView
    load: LoadView
    runs: RunsCount
    storage: StorageView


class ErrorDetail(BaseModel):
    """The body of every error that is not a 422: one sentence (and, for a limit, its name)."""

    detail: str
    limit: str | None = Field(
        None, description="the setting whose limit was reached (429, 507), e.g. max_runs_per_client"
    )


def clean_label(text: str) -> str | None:
    """A run's label as it is stored: its words joined by single spaces (line breaks, tabs
    and other control characters go), None for one with no words. ValueError, naming the
    bound, for one longer than ``MAX_LABEL_LENGTH``."""
    words = "".join(c if c.isprintable() else " " for c in text).split()
    label = " ".join(words)
    if len(label) > MAX_LABEL_LENGTH:
        raise ValueError(f"a label is at most {MAX_LABEL_LENGTH} characters; this one has {len(label)}")
    return label or None


def timestamp(unix_s: float | None) -> datetime | None:
    return None if unix_s is None else datetime.fromtimestamp(unix_s, UTC)
