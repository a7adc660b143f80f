"""Worst cases, found on purpose: a search of a study's axes box for the least
``min_funnel_margin``, by CMA-ES, beside plain random sampling at the same budget.

    box = search_box(study)                                  # ValidationError naming the axis
    found = find_worst(study, budget=40, evaluate=on_engine(engine))
    found.searches["cma_es"].worst.kpis["min_funnel_margin"]

**The box.** A ``uniform`` axis searches ``[lo, hi]``; a ``normal`` axis the range its draws
lie in, ``clip`` or else mean +- 4 sd (:data:`studies.spec.NORMAL_CLIP_SD`), the range the
study was checked over; a ``grid`` of one value is fixed at it. A grid of several values has
no range to search and is refused, as is a range of no width (lo = hi, sd = 0) and a study
with nothing to search. The study's ``samples`` is not used: the budget says how many runs.

**A point.** The values of one candidate make a study of their own, :func:`point_study`: the
spec with every axis a grid of its one value, one sample. Its sample 0 is what each engine
runs (any engine, as for a study), what the search scores, and what `auv-ppc study sample ID
0` replays, bit for bit, once the worst point's study is stored (:func:`store_worst`). Every
point's drawn Scenario seeds (a Gauss-Markov current's) are sample 0's of the spec's seed: the
same noise for every point, so the search compares perturbations, not noise.

**The score** (lower is worse) is the point's ``min_funnel_margin``: above 0 it held, below 0 a
funnel was left (an exit, a divergence: the end state's margin). A run that did not hold scores
its margin less :data:`NOT_HELD_OFFSET`, below every run that held: a run cut short with its
errors still inside the funnels (a step underflow in the first microseconds, from a start near
a funnel's bound) keeps a positive margin, and is still worse than any run that held. So the
worst point is the run that did not hold with the least margin, else the held run with the
least. A refused point (its start outside the funnel, not run) is no candidate worst case: it
scores :data:`REFUSED_SCORE`, above any margin a run can have (at most 0.5, centred), so the
search moves away from it.

**The searches**, each of ``budget`` runs: CMA-ES (the ``cmaes`` package) in the box scaled to
the unit cube, from its centre with step :data:`SIGMA0`, its default population (4 + 3 ln d
for d axes) a generation, handed to the engine together; a last, partial generation is run and
not told; a converged search restarts from the centre. Random: ``budget`` points uniform in the
box. Both are seeded from the search's seed alone (not from the engine or its workers), so the
same study, budget and seed give the same points and the same worst sample.
"""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib.metadata import version
from typing import Any

import numpy as np
from pydantic import JsonValue, ValidationError
from pydantic_core import InitErrorDetails

from sim_core.cache import code_digest
from studies.engines import Engine, SampleResult, run_sample
from studies.kpis import HELD, REFUSED, outcome
from studies.spec import MAX_SAMPLES, GridAxis, NormalAxis, Study, UniformAxis, error_detail, with_grids
from studies.store import StudyStore

#: the KPI the search minimises
OBJECTIVE = "min_funnel_margin"
#: what a refused point scores: above any margin a run can have (at most 0.5)
REFUSED_SCORE = 1.0
#: a run that did not hold scores its margin less this: below every run that held
NOT_HELD_OFFSET = 1.0
#: CMA-ES's first step, as a fraction of each axis's range
SIGMA0 = 0.3
#: the most runs one search may take (a study's sample limit)
MAX_BUDGET = MAX_SAMPLES
#: the searches, by the name the summary gives them, in the order they run
METHODS = ("cma_es", "random")
#: points of the random search handed to the engine at once
RANDOM_CHUNK = 32

#: runs the points' studies, each its sample 0, and returns their results in the same order
Evaluate = Callable[[Sequence[Study]], list[SampleResult]]
#: called as runs come back: (runs done, runs in all)
OnProgress = Callable[[int, int], None]


@dataclass(frozen=True)
class Box:
    """The searched axes with their ranges, and the axes fixed at one value."""

    ranges: dict[str, tuple[float, float]]
    fixed: dict[str, JsonValue]

    def values(self, x: np.ndarray) -> dict[str, float]:
        """The axis values at ``x``, a point of the unit cube (one coordinate per range)."""
        return {p: lo + float(xi) * (hi - lo) for (p, (lo, hi)), xi in zip(self.ranges.items(), x)}


def search_box(study: Study) -> Box:
    """The box of ``study``'s axes (module docstring); raises ValidationError naming each axis
    that cannot be searched (``axes.PATH.grid``, ``axes.PATH.uniform``...) or ``axes``."""
    ranges: dict[str, tuple[float, float]] = {}
    fixed: dict[str, JsonValue] = {}
    errors: list[InitErrorDetails] = []
    for path, axis in study.axes.items():
        if isinstance(axis, GridAxis):
            if len(axis.grid) == 1:
                fixed[path] = axis.grid[0]
            else:
                errors.append(
                    error_detail(
                        ("axes", path, "grid"),
                        axis.grid,
                        f"a worst-case search needs a range, not a grid of {len(axis.grid)} values: "
                        'write {"uniform": [lo, hi]}, or a grid of one value to fix the axis',
                    )
                )
        elif isinstance(axis, UniformAxis):
            lo, hi = axis.uniform
            if lo < hi:
                ranges[path] = (lo, hi)
            else:
                errors.append(
                    error_detail(
                        ("axes", path, "uniform"),
                        list(axis.uniform),
                        f"a worst-case search needs lo < hi (got lo = hi = {lo})",
                    )
                )
        else:
            assert isinstance(axis, NormalAxis)
            lo, hi = axis.bounds
            if lo < hi:
                ranges[path] = (lo, hi)
            elif axis.clip is not None:
                errors.append(
                    error_detail(
                        ("axes", path, "clip"),
                        list(axis.clip),
                        f"a worst-case search needs clip lo < hi (got lo = hi = {lo})",
                    )
                )
            else:
                errors.append(
                    error_detail(
                        ("axes", path, "normal", 1),
                        axis.normal[1],
                        "a worst-case search needs sd > 0 (it searches mean +- 4 sd)",
                    )
                )
    if not errors and not ranges:
        errors.append(
            error_detail(
                ("axes",),
                sorted(study.axes),
                "a worst-case search needs at least one uniform or normal axis to search (got none)",
            )
        )
    if errors:
        raise ValidationError.from_exception_data("Study", errors)
    return Box(ranges, fixed)


def check_budget(budget: int) -> None:
    """Raise ValueError unless ``budget`` (runs per search) is within 1..:data:`MAX_BUDGET`."""
    if isinstance(budget, bool) or not isinstance(budget, int) or not 1 <= budget <= MAX_BUDGET:
        raise ValueError(f"must be a whole number within 1..{MAX_BUDGET} (got {budget!r})")


def point_study(study: Study, values: Mapping[str, JsonValue], name: str = "") -> Study:
    """The study of one point: ``study`` with each axis a grid of its value in ``values``
    (an axis not in it keeps its one fixed value), one sample, named ``name``."""
    # a fixed axis is a grid of one already
    return with_grids(study, {p: [v] for p, v in values.items()}, 1, name)


def score(kpis: Mapping[str, Any]) -> float | None:
    """How bad the point is, the lower the worse (module docstring): None when refused; its
    ``min_funnel_margin`` when it held; its margin - 1 when it did not, below every run that
    held (a missing margin counted as 0)."""
    kind = outcome(kpis)
    if kind == REFUSED:
        return None
    margin = kpis.get(OBJECTIVE)
    m = 0.0
    if isinstance(margin, int | float) and not isinstance(margin, bool) and math.isfinite(margin):
        m = float(margin)
    return m if kind == HELD else m - NOT_HELD_OFFSET


@dataclass(frozen=True)
class Point:
    """One run of a search: its place in the search (from 0), its study, values and KPIs."""

    evaluation: int
    study: Study
    values: dict[str, Any]
    kpis: dict[str, Any]

    @property
    def score(self) -> float | None:
        return score(self.kpis)


@dataclass
class Search:
    """What one search found: its runs, the worst of them (None: every run refused)."""

    method: str
    description: str
    evaluations: int = 0
    refused: int = 0
    held: int = 0
    not_held: int = 0
    restarts: int = 0
    wall_s: float = 0.0
    worst: Point | None = None
    history: list[float | None] = field(default_factory=list)  # each run's score, in order

    def add(self, point: Point) -> None:
        self.evaluations += 1
        kind = outcome(point.kpis)
        if kind == REFUSED:
            self.refused += 1
        elif kind == HELD:
            self.held += 1
        else:
            self.not_held += 1
        s = point.score
        self.history.append(s)
        least = None if self.worst is None else self.worst.score  # set only with a score
        if s is not None and (least is None or s < least):  # the first of equal scores kept
            self.worst = point


@dataclass
class Found:
    """Both searches of :func:`find_worst`, and the box's centre (CMA-ES's first mean)."""

    box: Box
    budget: int
    seed: int
    centre: Point
    searches: dict[str, Search]


def _seed(seed: int, method: str, restart: int = 0) -> np.random.SeedSequence:
    """The seed of ``method``'s draws (its ``restart``-th start), from the search's seed alone."""
    return np.random.SeedSequence([seed, zlib.crc32(method.encode()), restart])


def in_process(points: Sequence[Study]) -> list[SampleResult]:
    """Run each point's sample 0 here, one after another (the tests' engine)."""
    return [run_sample(p.model_dump_json(), 0) for p in points]


def on_engine(engine: Engine) -> Evaluate:
    """Run the points on ``engine`` (started: one pool serves every point), all at once: each
    point is a map of its own, from a thread of its own (as :func:`studies.batch.run_studies`
    runs several studies), so a generation fills every worker."""

    def one(spec_json: str) -> SampleResult:
        results = list(engine.map(spec_json, [0]))
        return results[0]

    def evaluate(points: Sequence[Study]) -> list[SampleResult]:
        threads = ThreadPoolExecutor(max(2, 2 * engine.workers), thread_name_prefix="auv-ppc-worst")
        try:
            futures = [threads.submit(one, p.model_dump_json()) for p in points]
            return [f.result() for f in futures]
        finally:  # on an error or Ctrl-C, the caller stops the engine: its maps then end
            threads.shutdown(wait=False, cancel_futures=True)

    return evaluate


def find_worst(
    study: Study,
    budget: int,
    evaluate: Evaluate = in_process,
    seed: int | None = None,
    on_progress: OnProgress | None = None,
) -> Found:
    """Search ``study``'s box for the least ``min_funnel_margin``: CMA-ES and random
    sampling, ``budget`` runs each (and one more, the box's centre); ``seed`` (default: the
    study's) seeds both. Raises ValidationError for an axis that cannot be searched,
    ValueError for a budget outside 1..:data:`MAX_BUDGET`."""
    from cmaes import CMA

    box = search_box(study)
    check_budget(budget)
    seed = study.seed if seed is None else seed
    label = study.name or (study.base.preset or "a scenario")
    total = 1 + 2 * budget
    done = 0

    def run(name: str, xs: Sequence[np.ndarray], start: int) -> list[Point]:
        nonlocal done
        points = [point_study(study, box.values(x), name) for x in xs]
        results = evaluate(points)
        done += len(points)
        if on_progress is not None:
            on_progress(done, total)
        return [
            Point(start + i, p, values, kpis) for i, (p, (_, values, kpis)) in enumerate(zip(points, results))
        ]

    d = len(box.ranges)
    centre = run(f"centre of {label}", [np.full(d, 0.5)], 0)[0]
    bounds = np.tile([0.0, 1.0], (d, 1))

    def new_cma(restart: int) -> Any:
        state = int(_seed(seed, "cma_es", restart).generate_state(1)[0])
        return CMA(mean=np.full(d, 0.5), sigma=SIGMA0, bounds=bounds, seed=state)

    def name(method: str) -> str:
        return f"worst of {label} by {method}, budget {budget}, seed {seed}"

    t0 = time.perf_counter()
    cma = new_cma(0)
    found = Search("cma_es", f"CMA-ES (cmaes {version('cmaes')}), population {cma.population_size}")
    while found.evaluations < budget:
        xs = [cma.ask() for _ in range(cma.population_size)]
        k = min(len(xs), budget - found.evaluations)
        points = run(name("CMA-ES"), xs[:k], found.evaluations)
        for p in points:
            found.add(p)
        if k == len(xs):
            cma.tell([(x, REFUSED_SCORE if p.score is None else p.score) for x, p in zip(xs, points)])
            if cma.should_stop():
                found.restarts += 1
                cma = new_cma(found.restarts)
    found.wall_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    rng = np.random.default_rng(_seed(seed, "random"))
    xs_all = list(rng.random((budget, d)))
    rand = Search("random", f"uniform random sampling of the box (numpy {np.__version__})")
    for start in range(0, budget, RANDOM_CHUNK):
        for p in run(name("random sampling"), xs_all[start : start + RANDOM_CHUNK], start):
            rand.add(p)
    rand.wall_s = time.perf_counter() - t0
    return Found(box, budget, seed, centre, {"cma_es": found, "random": rand})


def store_worst(store: StudyStore, point: Point) -> str:
    """Store the point's study with its one sample (finished), so `auv-ppc study sample ID 0`
    replays it and compares; returns its id."""
    sid = point.study.id
    store.create(point.study, code_digest())
    store.add(sid, 0, point.values, point.kpis)
    store.set_status(sid, "finished")
    return sid


__all__ = [
    "METHODS",
    "OBJECTIVE",
    "REFUSED_SCORE",
    "Box",
    "Found",
    "Point",
    "Search",
    "check_budget",
    "find_worst",
    "in_process",
    "on_engine",
    "point_study",
    "score",
    "search_box",
    "store_worst",
]
