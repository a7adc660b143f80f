"""Which perturbation matters: Sobol indices over a study's axes, and the robustness boundary
along one of them.

    design = sobol_design(study, n=256, seed=0)        # N (D + 2) Saltelli rows, a PointSet
    result = run_sobol(study, 256, 0, sens_store, engine)
    bound = run_boundary(study, "vehicle.mass_scale.0", store, engine)

**Sobol** (SALib's Saltelli sampling and analysis, first-order ``S1`` and total ``ST``
indices, no second order): the unit hypercube is sampled by ``SALib.sample.sobol`` (a
scrambled Sobol sequence, seeded), and each column is mapped to its axis by the axis's inverse
CDF: ``lo + u (hi - lo)`` for a uniform axis, ``clip(mean + sd PHI^-1(u), lo, hi)`` for a
normal one, with the bounds ``study run`` clips its draws to (``clip``, or mean +- 4 sd), so
the inputs have the distributions ``study run`` draws. A grid axis is refused (a grid is a set
of cases, not a distribution). The base's seed fields are kept (none is drawn per sample),
so each KPI is a function of the axes alone. The rows run as a :class:`~studies.points.PointSet`
on the study engines and are stored apart from the studies (``sensitivity.sqlite3``).

A refused sample (its values make no valid Scenario, such as a start outside the funnel)
cannot run, and Sobol's estimators need every row: the design is checked point by point
before anything runs, and if any is refused the analysis is refused, with the count and the
first one, and nothing is run or stored. A KPI missing from some sample that ran (a run
that ended before it could be computed) gets no indices, with the count, rather than
indices over a subset.

**Boundary**: along one axis, the perturbation ``delta`` moves it from its nominal value
``x0`` (the base scenario's) to ``x0 - delta`` and ``x0 + delta``, whichever lie in the
axis's range. A probe at ``delta`` is a Study: the spec with that axis replaced by the grid of
those values, every other axis as the spec says (a random axis drawn per sample, a grid kept),
with ``samples`` samples in all, stored in ``studies.sqlite3`` like any study. It passes when
the Wilson 95 % lower bound of its held fraction, over the samples that ran (refused ones
apart, as :mod:`studies.kpis` counts them), is at least :data:`THRESHOLD`. Bisection over
``[0, delta_max]`` (``delta_max``: the farther end of the range from ``x0``) probes
``delta_max``, then 0, then midpoints until the bracket (a passing and a failing ``delta``)
is at most ``tol`` wide. It assumes the held fraction falls as ``delta`` grows; where it does
not, it finds a crossing, not necessarily the first.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from studies.engines import Engine
from studies.kpis import HELD, NOT_HELD, REFUSED, count_outcomes, wilson
from studies.points import PointSet
from studies.runner import OnSample, run_study
from studies.spec import MAX_SAMPLES, GridAxis, NormalAxis, Study, UniformAxis, refusal_reason, with_grids
from studies.store import StudyStore

#: the KPIs the Sobol indices are computed for
SOBOL_KPIS = ("min_funnel_margin", "iae_norm")
#: the fewest base samples N: the bootstrap intervals rest on N rows, and at 16 they are
#: already wide; N is a power of two, where a Sobol sequence is balanced
MIN_N = 16
#: bootstrap resamples of the intervals (SALib's default)
RESAMPLES = 100
#: a probe passes when the Wilson 95 % lower bound of its held fraction is at least this
THRESHOLD = 0.95
#: samples a probe runs, by default: 80 held of 80 give a lower bound of 0.954, 79 of 80 0.933
PROBE_SAMPLES = 80
#: the default tolerance is the search range over 2 ** this: 5 midpoints after the two ends
BISECTIONS = 5
#: the sensitivity store's file name in the data directory (beside studies.sqlite3)
SENSITIVITY_DB = "sensitivity.sqlite3"


class SensitivityError(ValueError):
    """Bad input, found before anything runs: ``field`` names what is wrong (an option such
    as ``--n``, or an axis as ``axes.PATH``), the message what is allowed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


# --- axes ---------------------------------------------------------------------------------


def _ranged(study: Study, path: str, what: str) -> UniformAxis | NormalAxis:
    axis = study.axes[path]
    if isinstance(axis, GridAxis):
        raise SensitivityError(
            f"axes.{path}",
            f"{what} on a grid axis: a grid is a set of cases, not a range; give it "
            "{uniform: [lo, hi]} or {normal: [mean, sd]}, or fix its value in base.set",
        )
    lo, hi = axis.bounds
    if lo >= hi:
        where = "uniform" if isinstance(axis, UniformAxis) else ("clip" if axis.clip else "normal")
        raise SensitivityError(
            f"axes.{path}.{where}", f"lo ({lo:g}) must be less than hi ({hi:g}): a fixed value has no range"
        )
    return axis


def sobol_axes(study: Study) -> dict[str, UniformAxis | NormalAxis]:
    """The study's axes, each checked for Sobol: a range with lo < hi, no grid."""
    if not study.axes:
        raise SensitivityError("axes", "Sobol needs at least one uniform or normal axis (the spec has none)")
    return {path: _ranged(study, path, "Sobol") for path in study.axes}


def check_n(n: int, axes: int) -> None:
    """N: a power of two, at least :data:`MIN_N`, with N (axes + 2) samples at most MAX_SAMPLES."""
    top = 2 ** int(math.log2(MAX_SAMPLES // (axes + 2)))
    if n < MIN_N or n > top or n & (n - 1):
        raise SensitivityError(
            "--n",
            f"must be a power of two from {MIN_N} to {top} (N x (axes + 2) samples, at most "
            f"{MAX_SAMPLES:,}, with {axes} axes) (got {n})",
        )


def from_unit(axis: UniformAxis | NormalAxis, u: np.ndarray) -> np.ndarray:
    """Points of the unit interval mapped to the axis's distribution (its inverse CDF): a
    uniform's ``lo + u (hi - lo)``; a normal's ``mean + sd PHI^-1(u)``, clipped to its bounds
    as ``study run`` clips its draws."""
    lo, hi = axis.bounds
    if isinstance(axis, UniformAxis):
        return np.asarray(lo + u * (hi - lo), dtype=float)
    from scipy.special import ndtri

    mean, sd = axis.normal
    return np.asarray(np.clip(mean + sd * ndtri(u), lo, hi), dtype=float)


# --- Sobol --------------------------------------------------------------------------------


def _problem(names: list[str]) -> dict[str, Any]:
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def sobol_design(study: Study, n: int, seed: int) -> PointSet:
    """The N (D + 2) Saltelli rows over the study's D axes (no second-order rows), in the
    axes' distributions (module docstring), as a PointSet on the study's base. Raises
    :class:`SensitivityError` for a grid axis, an empty range or a bad N."""
    from SALib.sample import sobol as saltelli

    axes = sobol_axes(study)
    check_n(n, len(axes))
    if seed < 0:
        raise SensitivityError("--seed", f"must be at least 0 (got {seed})")
    names = list(axes)
    unit = saltelli.sample(_problem(names), n, calc_second_order=False, scramble=True, seed=seed)
    cols = [from_unit(axis, unit[:, j]) for j, axis in enumerate(axes.values())]
    points = np.column_stack(cols).tolist()
    name = f"sobol N={n} seed={seed}" + (f": {study.name}" if study.name else "")
    return PointSet(base=study.base, columns=names, points=points, name=name[:200])


@dataclass(frozen=True)
class Refusal:
    """The design's samples that make no valid Scenario: how many, and the first of them."""

    count: int
    total: int
    index: int
    values: dict[str, Any]
    reason: str

    def __str__(self) -> str:
        shown = ", ".join(f"{p} = {v:.6g}" for p, v in self.values.items())
        return (
            f"{self.count} of the {self.total} Sobol samples make no valid Scenario (refused: they "
            f"cannot run, and Sobol's estimators need every sample); the first, sample {self.index} "
            f"({shown}): {self.reason}. Narrow the axes so that every value combination runs."
        )


def refused_points(design: PointSet) -> Refusal | None:
    """Every sample of ``design`` checked as the engines would build it (a Scenario
    validation each, about 0.1 ms): None when all are valid."""
    count, first = 0, None
    for k in range(design.n_samples):
        try:
            design.scenario(k)
        except (ValueError, ValidationError) as exc:
            count += 1
            if first is None:
                first = (k, refusal_reason(exc))
    if first is None:
        return None
    return Refusal(count, design.n_samples, first[0], design.values(first[0]), first[1])


def sobol_indices(names: list[str], y: np.ndarray, seed: int) -> dict[str, dict[str, float]]:
    """First-order and total indices of each of ``names`` from the outputs ``y`` of a
    :func:`sobol_design` (in its order), each with the half-width of its 95 % bootstrap
    interval (``S1 +- S1_conf``): SALib's analysis, seeded."""
    from SALib.analyze import sobol as analysis

    res = analysis.analyze(
        _problem(names),
        np.asarray(y, dtype=float),
        calc_second_order=False,
        conf_level=0.95,
        num_resamples=RESAMPLES,
        seed=np.random.default_rng(seed),  # a generator: SALib takes a seed of 0 for none
    )
    keys = ("S1", "S1_conf", "ST", "ST_conf")
    return {name: {k: float(res[k][j]) for k in keys} for j, name in enumerate(names)}


def kpi_indices(
    names: list[str], rows: list[dict[str, Any]], kpi: str, seed: int
) -> dict[str, dict[str, float]] | str:
    """The indices of ``kpi`` over the design's rows (KPIs by index), or why there are none."""
    vals = [r.get(kpi) for r in rows]
    missing = sum(1 for v in vals if not isinstance(v, int | float) or not math.isfinite(v))
    if missing:
        return (
            f"{missing} of {len(rows)} samples have no {kpi} (their runs ended before it could be computed)"
        )
    y = np.asarray(vals, dtype=float)
    if float(np.var(y)) == 0.0:
        return f"{kpi} is the same in every sample ({y[0]:g}): no variance to apportion"
    return sobol_indices(names, y, seed)


def run_sobol(
    design: PointSet,
    n: int,
    seed: int,
    store: StudyStore,
    engine: Engine,
    on_sample: OnSample | None = None,
    on_start: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Run ``design`` (a :func:`sobol_design` of N = ``n``, checked by :func:`refused_points`:
    the samples not yet in ``store``, the sensitivity store) on ``engine`` and analyse it;
    the summary (``indices``: per KPI, per axis, S1, S1_conf, ST, ST_conf; or the reason a
    KPI has none), with the analysis seeded by ``seed``."""
    from importlib.metadata import version

    t0 = time.perf_counter()
    before = store.count(design.id)
    sid = run_study(design, store, engine, on_sample=on_sample, on_start=on_start)
    rows = [kp for _, _, kp in store.samples(sid)]
    counts = count_outcomes(rows)
    indices: dict[str, Any] = {}
    for kpi in SOBOL_KPIS:
        got = kpi_indices(design.columns, rows, kpi, seed)
        indices[kpi] = {"error": got} if isinstance(got, str) else got
    return {
        "design": sid,
        "method": f"Sobol, Saltelli sampling (SALib {version('SALib')}), first-order and total indices",
        "N": n,
        "seed": seed,
        "axes": design.columns,
        "samples": design.n_samples,
        "ran_now": design.n_samples - before,
        "held": counts[HELD],
        "not_held": counts[NOT_HELD],
        "refused": counts[REFUSED],
        "conf_level": 0.95,
        "indices": indices,
        "wall_s": time.perf_counter() - t0,
    }


# --- boundary -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Probe:
    """One probe of the boundary: its perturbation, the axis values it ran at, its samples'
    outcomes (``ran``: held and not held; refused apart), the Wilson 95 % interval of the
    held fraction of those that ran, and whether the lower bound reached :data:`THRESHOLD`."""

    delta: float
    values: list[float]
    held: int
    ran: int
    refused: int
    lower: float
    upper: float
    passes: bool
    study: str = ""


def judge(delta: float, values: list[float], held: int, ran: int, refused: int, study: str = "") -> Probe:
    """A probe's verdict from its counts (refused samples are in no fraction)."""
    lo, hi = wilson(held, ran)
    return Probe(delta, values, held, ran, refused, lo, hi, lo >= THRESHOLD, study)


@dataclass(frozen=True)
class Boundary:
    """The search's end: ``status`` ``bracketed`` (``boundary`` = ``interval[0]`` passed,
    ``interval[1]`` failed, at most ``tol`` apart), ``holds_over_range`` (``delta_max``
    passed: the boundary is beyond the range) or ``fails_at_nominal`` (0 failed: no
    boundary, no interval); every probe in the order run."""

    status: str
    boundary: float | None
    interval: tuple[float, float] | None
    probes: list[Probe]


def bisect(probe: Callable[[float], Probe], delta_max: float, tol: float) -> Boundary:
    """The largest passing perturbation in ``[0, delta_max]``, to within ``tol``: probe
    ``delta_max``, then 0, then the bracket's midpoint until it is at most ``tol`` wide."""
    probes = [probe(delta_max)]
    if probes[-1].passes:
        return Boundary("holds_over_range", delta_max, (delta_max, delta_max), probes)
    probes.append(probe(0.0))
    if not probes[-1].passes:
        return Boundary("fails_at_nominal", None, None, probes)
    good, bad = 0.0, delta_max
    while bad - good > tol * (1 + 1e-9):  # (range / 2**k, halved k times, is not exact)
        mid = 0.5 * (good + bad)
        probes.append(probe(mid))
        if probes[-1].passes:
            good = mid
        else:
            bad = mid
    return Boundary("bracketed", good, (good, bad), probes)


def min_probe_samples() -> int:
    """The fewest samples with which a probe can pass at all (every one held)."""
    n = 1
    while wilson(n, n)[0] < THRESHOLD:
        n += 1
    return n


def nominal(study: Study, path: str) -> float:
    """The base scenario's value at ``path`` (a tuple's element by its index)."""
    node: Any = study.base_scenario().model_dump(mode="json")
    for key in path.split("."):
        node = node[int(key)] if isinstance(node, list) else node[key]
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise SensitivityError(f"axes.{path}", f"the base's value ({node!r}) is not a number to perturb")
    return float(node)


@dataclass(frozen=True)
class BoundaryPlan:
    """A checked boundary search: the axis, its nominal value and range, the largest
    perturbation, the tolerance and the samples a probe runs."""

    axis: str
    nominal: float
    lo: float
    hi: float
    delta_max: float
    tol: float
    samples: int

    def values(self, delta: float) -> list[float]:
        """The axis values of the probe at ``delta``: ``x0 - delta`` and ``x0 + delta``,
        those within the range (once, for ``delta`` 0)."""
        x0, slack = self.nominal, 1e-12 * max(1.0, abs(self.lo), abs(self.hi))
        out = [x0 - delta, x0 + delta] if delta > 0 else [x0]
        return [v for v in out if self.lo - slack <= v <= self.hi + slack]


def plan_boundary(
    study: Study, axis: str, samples: int = PROBE_SAMPLES, tol: float | None = None
) -> BoundaryPlan:
    """Check a boundary search before anything runs; raises SensitivityError naming the
    option or the axis, and what is allowed."""
    if axis not in study.axes:
        known = ", ".join(study.axes) or "none"
        raise SensitivityError("--axis", f"no axis {axis!r} in the spec (its axes: {known})")
    lo, hi = _ranged(study, axis, "a boundary").bounds
    x0 = nominal(study, axis)
    if not lo <= x0 <= hi:
        raise SensitivityError(
            f"axes.{axis}",
            f"the base's value {x0:g} (the nominal the perturbation is measured from) must lie in "
            f"the axis's range [{lo:g}, {hi:g}]",
        )
    fewest = min_probe_samples()
    if not fewest <= samples <= MAX_SAMPLES:
        raise SensitivityError(
            "--samples",
            f"must be from {fewest} (the fewest whose Wilson lower bound can reach {THRESHOLD}, all "
            f"held) to {MAX_SAMPLES:,} (got {samples})",
        )
    delta_max = max(hi - x0, x0 - lo)
    tol = delta_max / 2**BISECTIONS if tol is None else tol
    if not 0 < tol < delta_max:
        raise SensitivityError("--tol", f"must be within (0, {delta_max:g}), the search range (got {tol:g})")
    return BoundaryPlan(axis, x0, lo, hi, delta_max, tol, samples)


def probe_study(study: Study, plan: BoundaryPlan, delta: float) -> Study:
    """The Study of the probe at ``delta``: the axis a grid of :meth:`BoundaryPlan.values`,
    the other axes as the spec has them, ``plan.samples`` samples at least in all."""
    values = plan.values(delta)
    others = math.prod(len(a.grid) for p, a in study.grid_axes.items() if p != plan.axis)
    per = math.ceil(plan.samples / (others * len(values)))
    label = f"boundary of {plan.axis} at +-{delta:.6g}" + (f": {study.name}" if study.name else "")
    return with_grids(study, {plan.axis: values}, per, label)


def varies_otherwise(study: Study, axis: str) -> bool:
    """Whether anything but ``axis`` differs between a probe's samples at one value (another
    random axis, or a drawn seed): else they are the same run, repeated."""
    return any(p != axis for p in study.random_axes) or bool(study.seed_paths)


def probe_outcome(store: StudyStore, probe: Study, plan: BoundaryPlan, delta: float) -> Probe:
    counts = count_outcomes(kp for _, _, kp in store.samples(probe.id))
    ran = counts[HELD] + counts[NOT_HELD]
    return judge(delta, plan.values(delta), counts[HELD], ran, counts[REFUSED], probe.id)


def run_boundary(
    study: Study,
    plan: BoundaryPlan,
    store: StudyStore,
    engine: Engine,
    on_probe: Callable[[Probe], None] | None = None,
    on_sample: OnSample | None = None,
    on_start: Callable[[str, int, int], None] | None = None,
) -> dict[str, Any]:
    """Bisect ``plan`` (from :func:`plan_boundary`): each probe a study run on ``engine``
    and stored in ``store``; the summary, every probe with it."""
    t0 = time.perf_counter()

    def probe(delta: float) -> Probe:
        sub = probe_study(study, plan, delta)
        run_study(sub, store, engine, on_sample=on_sample, on_start=on_start)
        out = probe_outcome(store, sub, plan, delta)
        if on_probe is not None:
            on_probe(out)
        return out

    found = bisect(probe, plan.delta_max, plan.tol)
    return {
        "axis": plan.axis,
        "nominal": plan.nominal,
        "range": [plan.lo, plan.hi],
        "delta_max": plan.delta_max,
        "tol": plan.tol,
        "samples_per_probe": plan.samples,
        "threshold": THRESHOLD,
        "rule": (
            f"a perturbation holds when the Wilson 95 % lower bound of the fraction held, over the "
            f"samples that ran (refused apart), is at least {THRESHOLD}"
        ),
        "status": found.status,
        "boundary": found.boundary,
        "interval": None if found.interval is None else list(found.interval),
        "probes": [asdict(p) for p in found.probes],
        "samples_run": sum(p.ran + p.refused for p in found.probes),
        "wall_s": time.perf_counter() - t0,
    }


def probe_rows(probes: Iterable[Probe]) -> list[str]:
    """The probes as a table for a terminal."""
    lines = [f"{'delta':>12}  {'values':<28} {'held / ran':>11} {'refused':>7}  {'wilson lo':>9}  verdict"]
    for p in probes:
        vals = ", ".join(f"{v:.6g}" for v in p.values)
        verdict = "holds" if p.passes else "fails"
        counts = f"{p.held:>5} / {p.ran:<4} {p.refused:>7}"
        lines.append(f"{p.delta:>12.6g}  {vals:<28} {counts}  {p.lower:>9.3f}  {verdict}")
    return lines


def indices_rows(result: dict[str, Any]) -> list[str]:
    """The Sobol indices as a table for a terminal: per KPI, per axis, S1 and ST with their
    95 % intervals (+- the half-width)."""
    lines: list[str] = []
    width = max(len(a) for a in result["axes"])
    for kpi, per in result["indices"].items():
        lines.append(f"{kpi}:")
        if "error" in per:
            lines.append(f"  no indices: {per['error']}")
            continue
        lines.append(f"  {'axis':<{width}}  {'S1':>7} {'+-':>6}   {'ST':>7} {'+-':>6}")
        for axis, ix in per.items():
            s1 = f"{ix['S1']:>7.3f} {ix['S1_conf']:>6.3f}"
            lines.append(f"  {axis:<{width}}  {s1}   {ix['ST']:>7.3f} {ix['ST_conf']:>6.3f}")
    return lines


__all__ = [
    "SENSITIVITY_DB",
    "SOBOL_KPIS",
    "Boundary",
    "BoundaryPlan",
    "Probe",
    "SensitivityError",
    "bisect",
    "judge",
    "plan_boundary",
    "run_boundary",
    "run_sobol",
    "sobol_design",
    "sobol_indices",
]
