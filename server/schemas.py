"""REST schemas, one family per resource (``RunCreate`` in, ``RunPublic``/``RunsPublic`` out).

The Scenario itself is sim_core's model: a run is created from a Scenario, or from a preset
name with dotted-path overrides, exactly like ``auv-ppc run --preset NAME --set PATH=VALUE``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, create_model, model_validator

from sim_core.scenario import Gains, Scenario


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


#: a speed factor of simulated time over wall-clock time, or "max" (as fast as possible)
Speed = Union[Annotated[float, Field(ge=0.1, le=1e6)], Literal["max"]]
JSONValue = Union[float, int, str, bool, None, list[Any], dict[str, Any]]


# --- runs: in ---------------------------------------------------------------------------


class RunOptions(_In):
    """How a run streams (not part of the Scenario: they do not change its result)."""

    speed: Speed = Field(1.0, description="simulated seconds per wall-clock second, 0.1 .. "
                                          "max_speed, or \"max\" (unpaced)")
    frame_rate: float | None = Field(None, gt=0, le=1000, description=(
        "streamed frames per simulated second (default: the server's frame_rate, 30 Hz); the "
        "record grid is not changed: frames are a decimation of the recorded rows"))
    paused: bool = Field(False, description="start paused (send resume to go)")


class RunCreate(RunOptions):
    """A run from a preset (with overrides) or from a full Scenario, plus streaming options."""

    preset: str | None = Field(None, max_length=200, description="a preset name (GET /api/presets)",
                               examples=["demo-sinusoid"])
    overrides: dict[str, JSONValue] = Field(
        default_factory=dict, max_length=200,
        description='dotted-path overrides, e.g. {"duration": 20, "controller.gains.K2": 500}')
    scenario: Scenario | None = Field(None, description="a full Scenario (instead of preset)")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.preset is None) == (self.scenario is None):
            raise ValueError("give exactly one of preset and scenario")
        return self


def _body_kind(value: Any) -> str:
    if isinstance(value, dict) and set(value) & set(RunCreate.model_fields):
        return "run"
    if isinstance(value, BaseModel):
        return "run" if isinstance(value, RunCreate) else "scenario"
    return "scenario"


#: The body of POST /api/runs and /api/compare: a bare Scenario, or a RunCreate envelope
#: (told apart by its keys: preset, scenario, overrides, speed, frame_rate, paused).
RunCreateBody = Annotated[
    Union[Annotated[RunCreate, Tag("run")], Annotated[Scenario, Tag("scenario")]],
    Discriminator(_body_kind),
]
BODY_TAGS = ("run", "scenario")


def _partial_gains():
    fields = {}
    for name, f in Gains.model_fields.items():
        ann = Annotated[tuple([f.annotation, *f.metadata])] if f.metadata else f.annotation
        fields[name] = (ann | None, Field(None, description=f.description))
    return create_model("GainsUpdate", __config__=ConfigDict(extra="forbid"),
                        __doc__="Some gains to change (the rest stay); each bounded as in Gains.",
                        **fields)


GainsUpdate = _partial_gains()


class SpeedUpdate(_In):
    speed: Speed


# --- runs: out --------------------------------------------------------------------------

RunStatus = Literal["queued", "running", "paused", "finished", "diverged", "failed", "cancelled",
                    "interrupted"]
LIVE_STATUSES = ("queued", "running", "paused")


class EventPublic(BaseModel):
    """One entry of a run's event log: a control applied at a step boundary."""

    model_config = ConfigDict(extra="allow")

    t: float = Field(description="simulation time at which it was applied, s")
    type: Literal["set_gains", "pause", "resume", "speed"]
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


class RunLinks(BaseModel):
    self: str
    ws: str
    data_csv: str
    data_json: str


class RunPublic(BaseModel):
    id: str
    status: RunStatus
    reason: str | None = Field(None, description="why it ended, as a sentence (diverged, failed, ...)")
    created: datetime
    started: datetime | None = None
    finished: datetime | None = None
    name: str = Field(description="the scenario's name")
    law: str = Field(description="controller law: ppc (paper) or com (comparison)")
    group: str | None = Field(None, description="runs started together by POST /api/compare")
    scenario: dict[str, Any] = Field(description="the Scenario JSON the run was started with")
    metrics: dict[str, float | None] | None = None
    progress: Progress
    events: list[EventPublic] = Field(default_factory=list)
    ws_url: str = Field(description="websocket URL streaming this run")
    links: RunLinks


class RunsPublic(BaseModel):
    data: list[RunPublic]
    count: int = Field(description="runs stored in total")
    offset: int
    limit: int


class ComparePublic(BaseModel):
    group: str
    ppc: RunPublic = Field(description="the paper's law (32)")
    com: RunPublic = Field(description="the comparison law (51)")


class ControlPublic(BaseModel):
    run_id: str
    status: RunStatus
    applied: bool = Field(description="the worker has applied it (else it will at its next step)")
    event: EventPublic | None = None


# --- presets, health --------------------------------------------------------------------


class PresetSummary(BaseModel):
    name: str
    law: str
    duration: float
    description: str


class WorkersPublic(BaseModel):
    size: int
    alive: int
    ready: int
    busy: int


class RunsCount(BaseModel):
    active: int = Field(description="running or paused")
    queued: int


class HealthPublic(BaseModel):
    status: Literal["ok", "degraded"]
    version: str
    protocol: int = Field(description="websocket protocol version")
    workers: WorkersPublic
    runs: RunsCount


class Message(BaseModel):
    detail: str
