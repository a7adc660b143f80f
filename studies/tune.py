"""Gain tuning: search named gains (or funnel parameters) for the best objective over a set of
scenarios, under the constraints that every funnel holds and the inputs stay within limits.

    {"scenarios": [{"preset": "paper-case-1-k2000", "set": {"duration": 50}},
                   {"preset": "paper-case-2-k2000", "set": {"duration": 50}}],
     "params": {"controller.gains.K2": {"low": 100, "high": 5000, "log": true},
                "controller.gains.K1.2": {"low": 0.5, "high": 8}},
     "objective": "input_energy",
     "limits": {"tau_u": 2000, "tau_r": 500},
     "trials": 40, "seed": 0}

The optimiser is optuna's TPE sampler with the spec's seed, its constraints handled by
optuna (``Trial.set_constraint``: a trial is feasible when every constraint value is <= 0), trials
one after another, so a search is deterministic: the same spec gives the same trials. Each
trial runs its scenarios on a local process pool, in `auv-ppc run`'s chunks; given a
:class:`studies.engines.Gate` (a server's tunes: the study workers' turns, shared with the
studies), each scenario goes to the pool only in a turn of it, as a study's batch does.

The objective of a trial is the sum over its scenarios of ``iae_norm``, ``int_tau_u_sq``,
``int_tau_r_sq`` or ``input_energy`` (their sum); a scenario that stops early scores its value
up to then, but is infeasible (``held`` is false). The constraints: every scenario held, and
``max_abs_tau_u_after_1s`` <= ``limits.tau_u``, ``max_abs_tau_r_after_1s`` <= ``limits.tau_r``
on each (those given).
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import InitErrorDetails

from sim_core.presets import with_overrides
from sim_core.scenario import Scenario
from sim_core.simulate import simulate_chunked, warm_up
from studies.engines import Gate, give_back
from studies.kpis import sample_kpis
from studies.spec import Base, error_detail, refusal_reason

Objective = Literal["iae_norm", "int_tau_u_sq", "int_tau_r_sq", "input_energy"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Param(_Model):
    """A searched value: uniform on [low, high], or log-uniform with ``log``."""

    low: float = Field(strict=True, allow_inf_nan=False)
    high: float = Field(strict=True, allow_inf_nan=False)
    log: bool = Field(False, strict=True)

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if self.low >= self.high:
            raise ValueError(f"low ({self.low}) must be < high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError(f"log: low ({self.low}) must be > 0")
        return self


class Limits(_Model):
    tau_u: float | None = Field(None, strict=True, gt=0, description="max |tau_u| after 1 s, N")
    tau_r: float | None = Field(None, strict=True, gt=0, description="max |tau_r| after 1 s, N m")


class TuneSpec(_Model):
    scenarios: list[Base] = Field(min_length=1, max_length=200)
    params: dict[str, Param] = Field(min_length=1, max_length=32)
    objective: Objective = "iae_norm"
    limits: Limits = Limits()
    trials: int = Field(30, strict=True, ge=1, le=10_000)
    seed: int = Field(0, strict=True, ge=0, le=2**32 - 1)

    @model_validator(mode="after")
    def _check(self) -> Self:
        errors: list[InitErrorDetails] = []
        bases: list[Scenario] = []
        for i, base in enumerate(self.scenarios):
            try:
                bases.append(base.build())
            except ValidationError as exc:
                for err in exc.errors():
                    errors.append(
                        error_detail(("scenarios", i, *err["loc"][1:]), err.get("input"), err["msg"])
                    )
        for path, param in self.params.items():
            for where, value in (("low", param.low), ("high", param.high)):
                for sc in bases:
                    try:
                        with_overrides(sc, {path: value})
                    except (ValueError, ValidationError) as exc:
                        errors.append(error_detail(("params", path, where), value, refusal_reason(exc, path)))
                        break
        if errors:
            raise ValidationError.from_exception_data("TuneSpec", errors)
        return self

    def base_scenarios(self) -> list[Scenario]:
        return [b.build() for b in self.scenarios]


def _evaluate(scenario_json: str) -> dict[str, Any]:
    return sample_kpis(simulate_chunked(Scenario.model_validate_json(scenario_json)))


def _never() -> bool:
    return False


def _evaluate_all(
    jsons: list[str], pool: ProcessPoolExecutor | None, gate: Gate | None, stopped: Callable[[], bool]
) -> list[dict[str, Any]]:
    """The KPIs of each scenario of a trial, in their order: on ``pool`` if there is one (else
    here), and with a ``gate`` each only in a turn of it, as :class:`studies.engines.LocalEngine`
    takes them (waited for when none of the trial's runs, else taken while one is free), the
    turn given back with its wall seconds when the scenario is done."""
    if gate is None:
        return list(pool.map(_evaluate, jsons)) if pool is not None else [_evaluate(j) for j in jsons]
    if pool is None:
        out: list[dict[str, Any]] = []
        for j in jsons:
            gate.acquire(True, stopped)
            start = time.monotonic()
            try:
                out.append(_evaluate(j))
            finally:
                gate.release(time.monotonic() - start)
        return out
    futures: list[Future[dict[str, Any]]] = []
    for j in jsons:
        while True:
            running = [f for f in futures if not f.done()]
            if gate.acquire(not running, stopped):
                break
            wait(running, return_when=FIRST_COMPLETED)  # no turn free now: one of ours gives one back
        try:
            fut = pool.submit(_evaluate, j)
        except RuntimeError:  # the pool was shut down
            gate.release(0.0)
            raise
        fut.add_done_callback(give_back(gate))
        futures.append(fut)
    return [f.result() for f in futures]


def _objective_value(kpis: dict[str, Any], objective: Objective) -> float:
    if objective == "input_energy":
        parts = [kpis.get("int_tau_u_sq"), kpis.get("int_tau_r_sq")]
    else:
        parts = [kpis.get(objective)]
    if any(p is None for p in parts):
        return math.inf
    return float(sum(parts))  # type: ignore[arg-type]


def constraint_values(kpis: list[dict[str, Any]], limits: Limits) -> dict[str, float]:
    """optuna's constraints (feasible when each is <= 0): the scenarios not held, and the
    excess of the largest |tau_u|, |tau_r| after 1 s over its limit (those limited)."""
    out = {"not_held": float(sum(1 for k in kpis if not k["held"]))}
    for name, limit in (("tau_u", limits.tau_u), ("tau_r", limits.tau_r)):
        if limit is None:
            continue
        peaks = [k.get(f"max_abs_{name}_after_1s") for k in kpis]
        worst = max((p if p is not None else 1e300) for p in peaks)  # none recorded: infeasible
        out[f"{name}_excess"] = worst - limit
    return out


#: the limits' words and units, as an infeasible trial names them
_LIMIT_WORDS = {"tau_u": ("|tau_u|", "N"), "tau_r": ("|tau_r|", "N m")}


def why_infeasible(cons: dict[str, float], kpis: list[dict[str, Any]], limits: Limits) -> str | None:
    """Which constraints a trial failed and by how much, in a sentence ("K2 ...: held on 1
    of 2 scenarios; |tau_r| after 1 s peaked at 4,210 N m, 3,710 over its 500 limit"); None
    for a feasible trial."""
    parts = []
    if cons["not_held"] > 0:
        causes = sorted({str(k["end_cause"]) for k in kpis if not k["held"]})
        held = len(kpis) - int(cons["not_held"])
        parts.append(f"funnels held on {held} of {len(kpis)} scenario(s) (not held: {', '.join(causes)})")
    for name, (words, unit) in _LIMIT_WORDS.items():
        excess = cons.get(f"{name}_excess")
        if excess is None or excess <= 0:
            continue
        limit = getattr(limits, name)
        if excess >= 1e299:
            parts.append(f"{words} after 1 s was not recorded (no run reached 1 s)")
        else:
            parts.append(
                f"{words} after 1 s peaked at {limit + excess:,.0f} {unit}, {excess:,.0f} over its "
                f"{limit:,.0f} {unit} limit"
            )
    return "; ".join(parts) or None


#: called after each trial: (trial number, params, objective, feasible, best so far or None,
#: why it is infeasible: ``why_infeasible``, None for a feasible one)
OnTrial = Callable[[int, dict[str, float], float, bool, float | None, str | None], None]


def tune(
    spec: TuneSpec,
    workers: int = 1,
    on_trial: OnTrial | None = None,
    isolate: bool = False,
    gate: Gate | None = None,
    stopped: Callable[[], bool] = _never,
) -> dict[str, Any]:
    """Run the search; returns the best feasible trial (or None) and every trial.

    ``isolate``: simulate in a pool of worker processes even with one worker (the run
    service's tunes: the server's own process stays free to answer). An exception raised by
    ``on_trial`` stops the search after that trial (the server's cancel).

    ``gate``: each scenario of a trial is simulated only in a turn of it (see
    :func:`_evaluate_all`), its wall time charged to it; the gate's own error (a spent
    budget) ends the search, and so does ``stopped()`` turning true while it waits for a
    turn (:class:`studies.engines.EngineStopped`). Without one, no turn is asked."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    bases = spec.base_scenarios()

    sampler = optuna.samplers.TPESampler(seed=spec.seed)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    pool = (
        ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=warm_up)
        if workers > 1 or isolate
        else None
    )
    trials: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    try:
        for _ in range(spec.trials):
            trial = study.ask()
            params = {
                path: trial.suggest_float(path, p.low, p.high, log=p.log) for path, p in spec.params.items()
            }
            jsons = [with_overrides(sc, params).model_dump_json() for sc in bases]
            kpis = _evaluate_all(jsons, pool, gate, stopped)
            value = sum(_objective_value(k, spec.objective) for k in kpis)
            cons = constraint_values(kpis, spec.limits)
            for name, c in cons.items():
                trial.set_constraint(name, c)
            feasible = all(c <= 0 for c in cons.values())
            study.tell(trial, value if math.isfinite(value) else 1e300)
            why = None if feasible else why_infeasible(cons, kpis, spec.limits)
            row = {"trial": trial.number, "params": params, "objective": value, "feasible": feasible}
            row["constraints"] = cons
            row["why"] = why
            trials.append(row)
            if feasible and (best is None or value < best["objective"]):
                best = row
            if on_trial is not None:
                so_far = None if best is None else best["objective"]
                on_trial(trial.number, params, value, feasible, so_far, why)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return {"best": best, "trials": trials}


def best_scenario(spec: TuneSpec, params: dict[str, float], objective: float) -> Scenario:
    """The first scenario with the best gains: a preset-like Scenario for `run --scenario`."""
    sc = with_overrides(spec.base_scenarios()[0], params)
    text = ", ".join(f"{p} = {v:.6g}" for p, v in params.items())
    limits = spec.limits.model_dump(exclude_none=True)
    desc = (
        f"Tuned by `auv-ppc tune` ({spec.trials} trials, TPE seed {spec.seed}): {text}. Objective "
        f"{spec.objective} summed over {len(spec.scenarios)} scenario(s) = {objective:.6g}; every funnel "
        f"held on each" + (f", inputs after 1 s within {limits}" if limits else "") + f". Base: {sc.name}."
    )
    return sc.model_copy(update={"name": f"tuned-{sc.name}"[:100], "description": desc[:4000]})
