"""The KPIs of one sample, and the summary of a study.

One sample's KPIs, named as the metrics `auv-ppc run` prints them (sim_core/metrics.py):

| KPI | meaning | unit |
|---|---|---|
| ``status`` | ``finished`` or ``diverged`` (``invalid``: its values make no valid Scenario) | |
| ``end_cause`` | why it ended (sim_core/outcome.py; ``invalid`` as status) | |
| ``held`` | every funnel held to the end: completed, and ``min_funnel_margin`` > 0 | |
| ``t_end`` | simulated time reached | s |
| ``min_funnel_margin`` | least distance of an error to its nearer bound / funnel width | 1 |
| ``settling_e_x``, ``settling_e_y``, ``settling_e_psi`` | Table 1's settling times (None: never) | s |
| ``iae_norm`` | integral of the 2-norm of (e_x, e_y, e_psi) | m s (mixed) |
| ``max_abs_tau_u_after_1s``, ``max_abs_tau_r_after_1s`` | peak input after the first second | N, N m |
| ``max_abs_tau_u``, ``max_abs_tau_r`` | peak input over the whole run (the first milliseconds') | N, N m |
| ``int_tau_u_sq``, ``int_tau_r_sq`` | input energy: integral of tau^2 | N^2 s, N^2 m^2 s |
| ``max_abs_sway_mismatch`` | peak of the sway mismatch, max abs(X_d2 - v) | m/s |
| ``steps`` | integrator steps | |
| ``wall_s`` | integration wall time of the sample (as `run` prints it); not reproducible | s |

Every KPI but ``wall_s`` is bit-for-bit reproducible from the sample's Scenario.

Every sample is one of three :data:`OUTCOMES` (:func:`outcome`): ``held``, ``not_held`` (it
ran, and a funnel did not hold to its end: an exit, a divergence, a run cut short) or
``refused`` (status ``invalid``: its values make no valid Scenario, e.g. a start outside its
funnel, so it was not run). A fraction held is over the samples that ran, with the refused
count beside it: :func:`summarise` for the summary JSON, `auv-ppc study show`, REST and the
dashboard, and the robustness report's tables (auv_ppc/robustness.py), all alike.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from sim_core.jsonsafe import json_safe
from sim_core.outcome import EndCause
from sim_core.simulate import Result

#: the metrics of sim_core.metrics a sample keeps, in the order of results.csv
METRIC_KPIS = (
    "t_end",
    "min_funnel_margin",
    "settling_e_x",
    "settling_e_y",
    "settling_e_psi",
    "iae_norm",
    "max_abs_tau_u_after_1s",
    "max_abs_tau_r_after_1s",
    "max_abs_tau_u",  # the reproduction report's tables show the overall peaks too
    "max_abs_tau_r",
    "int_tau_u_sq",
    "int_tau_r_sq",
    "max_abs_sway_mismatch",
    "steps",
    "wall_s",
)
#: every KPI column of results.csv, in order
KPI_COLUMNS = ("status", "end_cause", "held", *METRIC_KPIS)
#: z of a two-sided 95 % interval: the 0.975 quantile of the standard normal
Z95 = 1.959963984540054
#: the quantiles the summary gives of each numeric KPI
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
#: what became of a sample: it held, it ran and did not hold, or it was refused (not run)
HELD, NOT_HELD, REFUSED = "held", "not_held", "refused"
OUTCOMES = (HELD, NOT_HELD, REFUSED)


def sample_kpis(res: Result) -> dict[str, Any]:
    """The KPIs of one finished (or diverged) run, JSON-safe (non-finite numbers as None)."""
    m = res.metrics
    margin = m.get("min_funnel_margin")
    held = res.end_cause == EndCause.COMPLETED and margin is not None and margin > 0
    out: dict[str, Any] = {"status": res.status, "end_cause": str(res.end_cause), "held": held}
    for name in METRIC_KPIS:
        if name == "t_end":
            out[name] = res.t_end
        elif name in ("steps", "wall_s"):
            out[name] = res.stats[name]
        else:
            out[name] = m.get(name)
    return dict(json_safe(out))


def invalid_kpis(reason: str) -> dict[str, Any]:
    """The KPIs of a sample whose values, together, make no valid Scenario (a combination
    that each axis checked alone could not show): status and end_cause ``invalid``, the
    reason, no metrics. The study goes on; the summary counts it as refused (not run), apart
    from the samples that ran."""
    out: dict[str, Any] = {"status": "invalid", "end_cause": "invalid", "held": False}
    out.update({name: None for name in METRIC_KPIS})
    out["reason"] = reason
    return out


def outcome(kpis: Mapping[str, Any]) -> str:
    """The sample's outcome, one of :data:`OUTCOMES`: ``refused`` when its values made no
    valid Scenario (status ``invalid``: not run), else ``held`` or ``not_held``."""
    if kpis.get("status") == "invalid":
        return REFUSED
    return HELD if kpis.get("held") else NOT_HELD


def count_outcomes(rows: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """How many of ``rows`` (each a sample's KPIs) had each outcome, in :data:`OUTCOMES` order."""
    counts = dict.fromkeys(OUTCOMES, 0)
    for kp in rows:
        counts[outcome(kp)] += 1
    return counts


def reproducible(kpis: Mapping[str, Any]) -> dict[str, Any]:
    """The KPIs without the wall-time ones (those that vary from run to run)."""
    return {k: v for k, v in kpis.items() if "wall" not in k}


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval for a binomial proportion (95 % by default).

    (p + z^2/2n -+ z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n), p = successes / n;
    (0, 1) for n = 0 (nothing is known).
    """
    if n == 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes ({successes}) must be within 0..n ({n})")
    p = successes / n
    z2 = z * z
    denom = 1 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # at 0 or n successes one bound is 0 or 1 exactly (the formula's rounding gives 1 - 1 ulp)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def summarise(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """From rows of KPIs: the samples, how many ran and how many were refused (not run), how
    many held and did not; the fraction held of those that ran, with its Wilson interval; the
    end causes of those that ran; and quantiles of every numeric KPI over the samples that
    have it."""
    counts = dict.fromkeys(OUTCOMES, 0)
    causes: dict[str, int] = {}
    values: dict[str, list[float]] = {k: [] for k in METRIC_KPIS}
    for kp in rows:
        result = outcome(kp)
        counts[result] += 1
        if result == REFUSED:
            continue
        cause = str(kp.get("end_cause"))
        causes[cause] = causes.get(cause, 0) + 1
        for k in METRIC_KPIS:
            v = kp.get(k)
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                values[k].append(float(v))
    held, refused = counts[HELD], counts[REFUSED]
    run = counts[HELD] + counts[NOT_HELD]
    lo, hi = wilson(held, run)
    quantiles: dict[str, dict[str, float | int]] = {}
    for k, vs in values.items():
        if not vs:
            continue
        a = np.asarray(vs)
        q: dict[str, float | int] = {"n": len(vs), "min": float(a.min()), "mean": float(a.mean())}
        for p in QUANTILES:
            q[f"q{round(100 * p):02d}"] = float(np.quantile(a, p))
        q["max"] = float(a.max())
        quantiles[k] = q
    return {
        "samples": run + refused,
        "run": run,
        "refused": refused,
        "held": held,
        "not_held": counts[NOT_HELD],
        "fraction_held": held / run if run else None,
        "fraction_held_ci95": [lo, hi],
        "end_causes": dict(sorted(causes.items())),
        "kpis": quantiles,
    }
