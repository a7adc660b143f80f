"""REST request and response schemas, one family per resource (``RunCreate`` in,
``RunPublic``/``RunsPublic`` out), over the service's models in :mod:`server.model`.

The Scenario itself is sim_core's model: a run is created from a Scenario, or from a preset
name with dotted-path overrides, exactly like ``auv-ppc run --preset NAME --set PATH=VALUE``.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from server.model import RunOptions, RunPage, RunView, Speed
from sim_core.scenario import Scenario

JSONValue = float | int | str | bool | None | list[Any] | dict[str, Any]


class RunCreate(RunOptions):
    """A run from a preset (with overrides) or from a full Scenario, plus streaming options."""

    preset: str | None = Field(
        None, max_length=200, description="a preset name (GET /api/presets)", examples=["demo-sinusoid"]
    )
    overrides: dict[str, JSONValue] = Field(
        default_factory=dict,
        max_length=200,
        description='dotted-path overrides, e.g. {"duration": 20, "controller.gains.K2": 500}',
    )
    scenario: Scenario | None = Field(None, description="a full Scenario (instead of preset)")

    @model_validator(mode="after")
    def _one_source(self) -> RunCreate:
        if (self.preset is None) == (self.scenario is None):
            raise ValueError("give exactly one of preset and scenario")
        return self

    def options(self) -> RunOptions:
        return RunOptions(speed=self.speed, frame_rate=self.frame_rate, paused=self.paused)


def _body_kind(value: Any) -> str:
    if isinstance(value, dict) and set(value) & set(RunCreate.model_fields):
        return "run"
    if isinstance(value, BaseModel):
        return "run" if isinstance(value, RunCreate) else "scenario"
    return "scenario"


#: The body of POST /api/runs and /api/compare: a bare Scenario, or a RunCreate envelope
#: (told apart by its keys: preset, scenario, overrides, speed, frame_rate, paused).
RunCreateBody = Annotated[
    Annotated[RunCreate, Tag("run")] | Annotated[Scenario, Tag("scenario")],
    Discriminator(_body_kind),
]
BODY_TAGS = ("run", "scenario")


class SpeedUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    speed: Speed


class RunPublic(RunView):
    """A run as REST returns it: the service's view plus its absolute websocket URL."""

    ws_url: str = Field(description="websocket URL streaming this run")

    @classmethod
    def of(cls, view: RunView, ws_url: str) -> RunPublic:
        fields = {k: v for k, v in view if k in RunView.model_fields}  # never a CreatedRun's token
        return cls(**fields, ws_url=ws_url)


class RunCreated(RunPublic):
    """A run as its create response shows it: with its control token (only there)."""

    control_token: str = Field(
        description=(
            "the run's control token: send it as X-Run-Token (REST) or ?run_token= (websocket) "
            "to pause, resume, retune, change speed, cancel or delete it; shown only here"
        )
    )

    @classmethod
    def with_token(cls, view: RunView, ws_url: str, control_token: str) -> RunCreated:
        return cls(**{**dict(view), "ws_url": ws_url, "control_token": control_token})


class RunsPublic(RunPage):
    data: list[RunPublic]  # type: ignore[assignment]


class ComparePublic(BaseModel):
    group: str
    control_token: str = Field(description="the group's control token: it controls both runs")
    ppc: RunCreated = Field(description="the paper's law (32)")
    com: RunCreated = Field(description="the comparison law (51)")


class PresetSummary(BaseModel):
    name: str
    law: str
    duration: float
    description: str
