"""The Study: a base scenario, axes over dotted Scenario paths, a sample count and a seed.

    {"base": {"preset": "demo-sinusoid", "set": {"duration": 30}},
     "axes": {"disturbance.speed": {"grid": [0.0, 0.2, 0.4]},
              "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]}},
     "samples": 4, "seed": 7}

Sample layout: the grid axes form a Cartesian product (in the order the axes are written, the
last one fastest); each grid point is repeated ``samples`` times, and the random axes are
drawn afresh for each repetition, so this study has 3 x 4 = 12 samples. Sample ``k`` is grid
point ``k // samples``, repetition ``k % samples``.

Reproducibility: the draw of random axis ``path`` for sample ``k`` comes from its own
generator, ``numpy.random.default_rng([seed, k, crc32(path)])``, so it depends on the
study's seed, the sample's index and the axis's name alone: not on the order samples run
in, nor on the other axes. Every integer ``seed`` field of the sample's Scenario (the
Gauss-Markov current's) is drawn the same way, unless an axis or ``base.set`` gives it
(``vary_seeds`` turns that off), so repetitions see different noise.

Checking: a Study is refused, before anything runs, like a Scenario: every grid value, both
ends of a uniform range and the mean and range of a normal draw are applied to the base
scenario and validated there; the error's ``loc`` names the axis (``axes.<path>.grid.1``).
"""

from __future__ import annotations

import hashlib
import math
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Annotated, Any, Self, Union

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    JsonValue,
    PrivateAttr,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import InitErrorDetails

from sim_core.cache import code_digest
from sim_core.errors import field_path, sentence
from sim_core.presets import UnknownPreset, load_preset, with_overrides
from sim_core.scenario import Scenario

#: samples one study may hold (every one is a run; the spec is checked sample by sample)
MAX_SAMPLES = 100_000
#: the most samples a Study may have here, and the setting that says so (a server sets its
#: own, so its refusal quotes its limit); checked before any axis value is looked at
SAMPLE_LIMIT: ContextVar[tuple[int, str]] = ContextVar("SAMPLE_LIMIT", default=(MAX_SAMPLES, ""))
#: set while a Study is validated where its per-value checks (:meth:`Study.check_values`)
#: must not run, e.g. on a server's event loop: the caller runs them afterwards, elsewhere
DEFER_VALUE_CHECKS: ContextVar[bool] = ContextVar("DEFER_VALUE_CHECKS", default=False)
#: how far a normal draw may go from its mean, in standard deviations, without a ``clip``:
#: draws beyond are clipped there, so every value a sample can take lies in the range the
#: study was checked over (the chance of a clip is 6e-5 a draw)
NORMAL_CLIP_SD = 4.0


@dataclass(frozen=True)
class CheckedValues:
    """What a study's per-value checks found for it to keep (:meth:`Study.value_check`):
    its base scenario, the Scenario seed fields each sample draws, and its :attr:`Study.id`
    (a digest of the whole spec: 12 ms of a server's event loop for 300 whole references)."""

    base: Scenario
    seed_paths: tuple[str, ...]
    id: str


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --- axes -----------------------------------------------------------------------------


class GridAxis(_Model):
    """Values taken in turn (any JSON value the field accepts: numbers, strings, lists)."""

    grid: list[JsonValue] = Field(min_length=1, max_length=10_000)


_Finite = Annotated[float, Field(allow_inf_nan=False)]


class UniformAxis(_Model):
    """A uniform draw on ``[lo, hi]``."""

    uniform: tuple[_Finite, _Finite]

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        lo, hi = self.uniform
        if lo > hi:
            raise ValueError(f"uniform: lo ({lo}) must be <= hi ({hi})")
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        """Where its values lie (as :attr:`NormalAxis.bounds`)."""
        return self.uniform


class NormalAxis(_Model):
    """A normal draw ``[mean, sd]``, clipped to ``clip`` (default: mean +- 4 sd)."""

    normal: tuple[_Finite, Annotated[float, Field(ge=0, allow_inf_nan=False)]]
    clip: tuple[_Finite, _Finite] | None = None

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.clip is not None and self.clip[0] > self.clip[1]:
            raise ValueError(f"clip: lo ({self.clip[0]}) must be <= hi ({self.clip[1]})")
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        """Where its values lie: its clip, else mean +- NORMAL_CLIP_SD sd."""
        if self.clip is not None:
            return self.clip
        mean, sd = self.normal
        return mean - NORMAL_CLIP_SD * sd, mean + NORMAL_CLIP_SD * sd


def _axis_kind(v: Any) -> str | None:
    keys = v.keys() if isinstance(v, dict) else vars(v).keys() if isinstance(v, BaseModel) else ()
    for kind in ("grid", "uniform", "normal"):
        if kind in keys:
            return kind
    return None


Axis = Annotated[
    Union[
        Annotated[GridAxis, Tag("grid")],
        Annotated[UniformAxis, Tag("uniform")],
        Annotated[NormalAxis, Tag("normal")],
    ],
    Discriminator(
        _axis_kind,
        custom_error_type="axis_kind",
        custom_error_message="an axis is {grid: [...]}, {uniform: [lo, hi]} or {normal: [mean, sd]}",
    ),
]


# --- the study ------------------------------------------------------------------------


class Base(_Model):
    """The scenario every sample starts from: a preset with ``--set``-style overrides, or a
    full Scenario."""

    preset: str | None = Field(None, description="a preset name (`auv-ppc presets`)")
    set: dict[str, JsonValue] = Field(
        default_factory=dict, description="dotted-path overrides, as `auv-ppc run --set` takes them"
    )
    scenario: Scenario | None = Field(None, description="a full Scenario instead of a preset")

    @model_validator(mode="after")
    def _one_source(self) -> Self:
        if (self.preset is None) == (self.scenario is None):
            raise ValueError("give exactly one of preset and scenario")
        return self

    def build(self) -> Scenario:
        """The base scenario; raises ValidationError naming ``base.preset`` or ``base.set.PATH``."""
        if self.scenario is not None:
            sc = self.scenario
        else:
            assert self.preset is not None
            try:
                sc = load_preset(self.preset)
            except UnknownPreset as exc:
                raise _error(("base", "preset"), self.preset, str(exc)) from None
        if not self.set:
            return sc
        try:
            return with_overrides(sc, dict(self.set))
        except ValidationError as exc:  # filed under the override that set the field, if one did
            errors = []
            for err in exc.errors():
                where = ".".join(str(x) for x in field_path(err["loc"]))
                # a model's own rule (funnel.x: ebar_inf <= ebar0) names the model, not a field
                under = [p for p in self.set if p == where or p.startswith(f"{where}.")]
                msg = sentence({k: v for k, v in err.items() if k != "input"})
                if len(under) == 1:
                    errors.append(error_detail(("base", "set", under[0]), self.set[under[0]], msg))
                else:
                    errors.append(error_detail(("base", "set"), None, f"{where}: {msg}"))
            raise ValidationError.from_exception_data("Study", errors) from None
        except ValueError as exc:  # a path that names no field: its message starts with it
            path = next((p for p in self.set if str(exc).startswith(f"{p}: ")), "")
            loc = ("base", "set", path) if path else ("base", "set")
            raise _error(loc, self.set.get(path), refusal_reason(exc, path)) from None


class Study(_Model):
    """A sweep or Monte Carlo study (module docstring: layout, seeds, checking)."""

    base: Base
    axes: dict[str, Axis] = Field(default_factory=dict, max_length=32)
    samples: int = Field(
        1, strict=True, ge=1, le=MAX_SAMPLES, description="draws of the random axes per grid point"
    )
    seed: int = Field(0, strict=True, ge=0, le=2**63 - 1, description="the study's seed")
    vary_seeds: bool = Field(
        True,
        strict=True,
        description="draw every Scenario seed field not on an axis or in base.set, per sample",
    )
    name: str = Field("", max_length=200)

    _base: Scenario | None = PrivateAttr(None)
    _seed_paths: tuple[str, ...] = PrivateAttr(())
    _id: str | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _check(self) -> Self:
        limit, setting = SAMPLE_LIMIT.get()
        if self.n_samples > limit:  # a count: before any value is looked at
            where = f" ({setting})" if setting else ""
            message = (
                f"the study has {self.n_samples:,} samples (grid points x samples); at most {limit:,}{where}"
            )
            raise ValidationError.from_exception_data(
                "Study", [error_detail(("samples",), self.samples, message)]
            )
        if not DEFER_VALUE_CHECKS.get():
            self.check_values()
        return self

    def check_values(self) -> Self:
        """Check every axis value against the base Scenario (each one a Scenario validation:
        10,000 grid values take about a second). The validator does it, unless
        :data:`DEFER_VALUE_CHECKS` is set, as a server does to run it off its event loop
        (there, :meth:`value_check` in another process, and :meth:`adopt` its answer)."""
        if self._base is not None:
            return self
        return self.adopt(self.value_check())

    def value_check(self) -> CheckedValues:
        """The per-value checks of :meth:`check_values`, without keeping their result:
        raises ValidationError naming every refused value, else returns what the study keeps
        of them (picklable, so another process may do the work and hand it back)."""
        base = self.base.build()
        errors: list[InitErrorDetails] = []
        for path, axis in self.axes.items():
            for where, value in _probes(axis):
                try:
                    with_overrides(base, {path: value})
                except ValidationError as exc:
                    if not _start_only(exc):
                        errors.append(error_detail(("axes", path, *where), value, refusal_reason(exc, path)))
                except ValueError as exc:
                    errors.append(error_detail(("axes", path, *where), value, refusal_reason(exc, path)))
        if errors:
            raise ValidationError.from_exception_data("Study", errors)
        fixed = set(self.axes) | set(self.base.set)
        seed_paths = tuple(p for p in _seed_fields(base.model_dump(mode="json")) if p not in fixed)
        return CheckedValues(base, seed_paths, self._digest(base))

    def adopt(self, checked: CheckedValues) -> Self:
        """Keep ``checked``, the :meth:`value_check` of this study (made here or elsewhere):
        the study is then checked, with its base scenario and drawn seed fields."""
        self._seed_paths = checked.seed_paths
        self._base = checked.base
        self._id = checked.id
        return self

    # --- layout -------------------------------------------------------------------------

    @property
    def grid_axes(self) -> dict[str, GridAxis]:
        return {p: a for p, a in self.axes.items() if isinstance(a, GridAxis)}

    @property
    def random_axes(self) -> dict[str, UniformAxis | NormalAxis]:
        return {p: a for p, a in self.axes.items() if isinstance(a, UniformAxis | NormalAxis)}

    @property
    def n_grid(self) -> int:
        return math.prod(len(a.grid) for a in self.grid_axes.values())

    @property
    def n_samples(self) -> int:
        return self.n_grid * self.samples

    @property
    def seed_paths(self) -> tuple[str, ...]:
        """The Scenario seed fields drawn per sample (empty with ``vary_seeds`` off)."""
        return self._seed_paths if self.vary_seeds else ()

    @property
    def columns(self) -> list[str]:
        """The value columns of a sample: the axes, then the drawn seeds."""
        return list(self.axes) + list(self.seed_paths)

    @property
    def id(self) -> str:
        """A digest of the spec (defaults filled in, axes in order), of the base scenario it
        names (a preset may change) and of the simulation's code: the same study, written
        again, has the same id, so running it again resumes it, but never over results an
        older simulation computed. Computed with the value checks (:class:`CheckedValues`)."""
        assert self._id is not None  # set by the validator
        return self._id

    def _digest(self, base: Scenario) -> str:
        h = hashlib.sha256(self.model_dump_json().encode())
        h.update(base.model_dump_json().encode())
        h.update(code_digest().encode())
        return h.hexdigest()[:12]

    def base_scenario(self) -> Scenario:
        assert self._base is not None  # set by the validator
        return self._base

    def values(self, index: int) -> dict[str, JsonValue]:
        """The values sample ``index`` gives each axis (and each drawn seed), from the
        study's seed and ``index`` alone."""
        if not 0 <= index < self.n_samples:
            raise IndexError(f"sample {index}: the study has samples 0 to {self.n_samples - 1}")
        point, _ = divmod(index, self.samples)
        grid = self.grid_axes
        sizes = [len(a.grid) for a in grid.values()]
        out: dict[str, JsonValue] = {}
        for (path, axis), i in zip(grid.items(), _unravel(point, sizes)):
            out[path] = axis.grid[i]
        for path, rnd in self.random_axes.items():
            out[path] = _draw(rnd, self._rng(index, path))
        if self.seed_paths:  # those the sample's scenario has (an axis may switch a kind)
            try:
                data = with_overrides(self.base_scenario(), out).model_dump(mode="json")
            except (ValueError, ValidationError):
                data = {}  # scenario() will say why
            for path in self.seed_paths:
                if _resolves(data, path):
                    out[path] = int(self._rng(index, path).integers(0, 2**32))
        return {p: out[p] for p in self.columns if p in out}

    def scenario(self, index: int) -> Scenario:
        """The Scenario of sample ``index``: the base with its values applied."""
        return with_overrides(self.base_scenario(), self.values(index))

    def _rng(self, index: int, path: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, index, zlib.crc32(path.encode())])


def with_grids(study: Study, grids: Mapping[str, Sequence[JsonValue]], samples: int, name: str) -> Study:
    """``study`` with the axes named in ``grids`` made grids of those values (the other axes as
    they are), ``samples`` samples, named ``name`` (cut to the 200 characters a name may have):
    the one-point studies of a worst-case search, the probes of a boundary."""
    data = study.model_dump(mode="json")
    data["axes"] = {p: ({"grid": list(grids[p])} if p in grids else a) for p, a in data["axes"].items()}
    data["samples"] = samples
    data["name"] = name[:200]
    return Study.model_validate(data)


def load_study(text: str) -> Study:
    """A Study from its JSON text (raises pydantic's ValidationError naming the field)."""
    return Study.model_validate_json(text)


# --- helpers --------------------------------------------------------------------------


def _probes(axis: GridAxis | UniformAxis | NormalAxis) -> Iterator[tuple[tuple[str | int, ...], Any]]:
    """The values an axis is checked with, and where in the axis each one is written."""
    if isinstance(axis, GridAxis):
        for i, v in enumerate(axis.grid):
            yield ("grid", i), v
    elif isinstance(axis, UniformAxis):
        for i, v in enumerate(axis.uniform):
            yield ("uniform", i), v
    else:
        yield ("normal", 0), axis.normal[0]
        where = "clip" if axis.clip is not None else "normal"
        for i, v in enumerate(axis.bounds):
            yield (where, i), v


def _draw(axis: UniformAxis | NormalAxis, rng: np.random.Generator) -> float:
    if isinstance(axis, UniformAxis):
        lo, hi = axis.uniform
        return float(rng.uniform(lo, hi))
    lo, hi = axis.bounds
    return float(np.clip(rng.normal(*axis.normal), lo, hi))


def _unravel(point: int, sizes: list[int]) -> list[int]:
    """The grid indices of grid point ``point`` (row-major, the last axis fastest)."""
    out = []
    for n in reversed(sizes):
        point, i = divmod(point, n)
        out.append(i)
    return out[::-1]


def _seed_fields(data: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted paths of every integer field named ``seed`` in a dumped Scenario."""
    out = []
    for k, v in data.items():
        if isinstance(v, dict):
            out += _seed_fields(v, f"{prefix}{k}.")
        elif k == "seed" and isinstance(v, int):
            out.append(f"{prefix}{k}")
    return out


def _resolves(data: dict[str, Any], path: str) -> bool:
    node: Any = data
    for k in path.split("."):
        if not isinstance(node, dict) or k not in node:
            return False
        node = node[k]
    return True


def _start_only(exc: ValidationError) -> bool:
    """Whether the Scenario refused only the start (an initial error outside its funnel).

    That is a property of a draw, not of the spec: an axis over the initial state (the
    robustness report's offsets) may reach beyond the funnel at an end, and the samples that
    do are stored as refused (status ``invalid``, with the Scenario's sentence) while the rest
    run.
    """
    return all(e["type"] == "start_outside_funnel" for e in exc.errors())


def refusal_reason(exc: ValueError | ValidationError, path: str = "") -> str:
    """Why an override was refused, without the value (the study's error quotes it) and
    without the field's path where it is the one ``path`` the error is filed under.

    Public for the specs built on this one (``studies.tune``) and for the engines, which
    store it as a refused sample's reason."""
    if not isinstance(exc, ValidationError):
        text = str(exc)
        return text[len(path) + 2 :] if path and text.startswith(f"{path}: ") else text
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in field_path(err["loc"]))
        msg = sentence({k: v for k, v in err.items() if k != "input"})
        parts.append(msg if where in ("", path) else f"{where}: {msg}")
    return "; ".join(parts)


def error_detail(loc: tuple[str | int, ...], value: Any, message: str) -> InitErrorDetails:
    """One error of a spec's ValidationError: ``message`` filed under ``loc``, quoting
    ``value`` (what a validator collects, to raise them all at once)."""
    return InitErrorDetails(type="value_error", loc=loc, input=value, ctx={"error": ValueError(message)})


def _error(loc: tuple[str | int, ...], value: Any, message: str) -> ValidationError:
    return ValidationError.from_exception_data("Study", [error_detail(loc, value, message)])


__all__ = [
    "Axis",
    "Base",
    "CheckedValues",
    "GridAxis",
    "NormalAxis",
    "Study",
    "UniformAxis",
    "error_detail",
    "load_study",
    "refusal_reason",
]
