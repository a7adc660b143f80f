"""A PointSet: samples given value by value, for the designs a Study's layout cannot express.

    {"points": [[0.93, 0.41], [1.12, 0.08]],
     "columns": ["vehicle.mass_scale.0", "disturbance.speed"],
     "base": {"preset": "demo-sinusoid", "set": {"duration": 30}}}

Sample ``k`` is the base scenario with ``points[k]`` applied to ``columns`` (in order): a
Sobol design's Saltelli rows (:mod:`studies.sensitivity`) are such a list. The engines run it
as they run a Study (:func:`studies.engines.run_sample` takes either), so its samples are as
reproducible: the values are written out, and the base's seed fields are the base's (none is
drawn per sample, so a sample's KPIs are a function of its values alone).

A PointSet is stored apart from the studies (``sensitivity.sqlite3``, through
:class:`studies.store.StudyStore`): the run service and ``study show`` read every study of
``studies.sqlite3`` as a :class:`~studies.spec.Study`.
"""

from __future__ import annotations

import hashlib
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, JsonValue, PrivateAttr, model_validator

from sim_core.cache import code_digest
from sim_core.presets import with_overrides
from sim_core.scenario import Scenario
from studies.spec import MAX_SAMPLES, Base


class PointSet(BaseModel):
    """Samples by their values: ``points[k]`` gives ``columns`` their values for sample ``k``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["points"] = "points"
    base: Base
    columns: list[str] = Field(min_length=1, max_length=32)
    points: list[list[JsonValue]] = Field(min_length=1, max_length=MAX_SAMPLES)
    name: str = Field("", max_length=200)

    _base: Scenario | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _rows(self) -> Self:
        width = len(self.columns)
        bad = next((k for k, row in enumerate(self.points) if len(row) != width), None)
        if bad is not None:
            raise ValueError(f"points.{bad}: {len(self.points[bad])} values for {width} columns")
        return self

    @property
    def n_samples(self) -> int:
        return len(self.points)

    @property
    def id(self) -> str:
        """A digest of the set, of its base scenario and of the simulation's code (as a
        Study's id): the same design, run again, resumes."""
        h = hashlib.sha256(self.model_dump_json().encode())
        h.update(self.base_scenario().model_dump_json().encode())
        h.update(code_digest().encode())
        return h.hexdigest()[:12]

    def base_scenario(self) -> Scenario:
        """The base scenario (built once; raises ValidationError naming ``base.*``)."""
        if self._base is None:
            self._base = self.base.build()
        return self._base

    def values(self, index: int) -> dict[str, JsonValue]:
        if not 0 <= index < self.n_samples:
            raise IndexError(f"sample {index}: the set has samples 0 to {self.n_samples - 1}")
        return dict(zip(self.columns, self.points[index]))

    def scenario(self, index: int) -> Scenario:
        """The Scenario of sample ``index``: the base with its values applied."""
        return with_overrides(self.base_scenario(), self.values(index))


__all__ = ["PointSet"]
