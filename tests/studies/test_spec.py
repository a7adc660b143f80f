"""The Study spec: its sample layout, reproducible draws, checking, and the summary's interval."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from studies.kpis import summarise, wilson
from studies.spec import Study

ISSUE_EXAMPLE = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 30}},
    "axes": {
        "disturbance.speed": {"grid": [0.0, 0.2, 0.4]},
        "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]},
    },
    "samples": 4,
    "seed": 7,
}


def study(**changes) -> Study:
    return Study.model_validate({**ISSUE_EXAMPLE, **changes})


EXAMPLE = study()
#: the example with one more random axis, written first
WIDER = study(axes={"initial.eta.1": {"normal": [2.0, 0.3]}, **ISSUE_EXAMPLE["axes"]})


def test_the_issue_example_has_3_x_4_samples_grid_major():
    assert EXAMPLE.n_samples == 12
    speeds = [EXAMPLE.values(k)["disturbance.speed"] for k in range(12)]
    assert speeds == [0.0] * 4 + [0.2] * 4 + [0.4] * 4
    masses = [EXAMPLE.values(k)["vehicle.mass_scale.0"] for k in range(12)]
    assert len(set(masses)) == 12 and all(0.7 <= m <= 1.3 for m in masses)
    sc = EXAMPLE.scenario(5)
    assert sc.duration == 30 and sc.disturbance.speed == 0.2
    assert sc.vehicle.mass_scale == (masses[5], 1.0, 1.0)


def test_two_grid_axes_form_a_product_the_last_fastest():
    s = study(
        axes={"disturbance.speed": {"grid": [0.1, 0.2]}, "controller.law": {"grid": ["ppc", "com"]}},
        samples=1,
    )
    got = [(s.values(k)["disturbance.speed"], s.values(k)["controller.law"]) for k in range(s.n_samples)]
    assert got == [(0.1, "ppc"), (0.1, "com"), (0.2, "ppc"), (0.2, "com")]
    with pytest.raises(IndexError):
        s.values(4)


@given(seed=st.integers(0, 2**63 - 1), index=st.integers(0, 11), order=st.permutations(range(12)))
def test_a_sample_s_values_come_from_the_seed_and_its_index_alone(seed, index, order):
    s = study(seed=seed)
    alone = s.values(index)
    # the same whatever came before it, in a fresh object, and in any order of the others
    in_order = {k: s.values(k) for k in order}
    assert in_order[index] == alone
    assert Study.model_validate_json(s.model_dump_json()).values(index) == alone
    # a draw depends on its axis's name, not on the other axes
    wider = Study.model_validate({**WIDER.model_dump(), "seed": seed})
    assert wider.values(index)["vehicle.mass_scale.0"] == alone["vehicle.mass_scale.0"]
    assert 0.7 <= alone["vehicle.mass_scale.0"] <= 1.3
    eta1 = wider.values(index)["initial.eta.1"]
    assert 2.0 - 4 * 0.3 <= eta1 <= 2.0 + 4 * 0.3  # clipped at 4 sd


def test_draws_are_uniform_and_normal_in_distribution():
    # 2000 draws: the mean of U(0.7, 1.3) within 4 standard errors (0.173/sqrt(2000) = 0.0039),
    # the sample sd of N(2, 0.3) within 5 % (its standard error is 0.3/sqrt(2*2000) = 1.6 %)
    s = study(axes=WIDER.model_dump()["axes"], samples=2000)
    u = np.array([s.values(k)["vehicle.mass_scale.0"] for k in range(2000)])
    n = np.array([s.values(k)["initial.eta.1"] for k in range(2000)])
    assert abs(u.mean() - 1.0) < 4 * 0.6 / math.sqrt(12 * 2000)
    assert abs(n.mean() - 2.0) < 4 * 0.3 / math.sqrt(2000)
    assert abs(n.std(ddof=1) / 0.3 - 1) < 0.05


def test_a_gauss_markov_seed_is_drawn_per_sample_unless_fixed():
    gm = {"preset": "demo-sinusoid", "set": {"disturbance.kind": "gauss-markov"}}
    s = Study.model_validate({"base": gm, "samples": 5, "seed": 3})
    assert s.columns == ["disturbance.seed"]
    seeds = [s.scenario(k).disturbance.seed for k in range(5)]  # type: ignore[union-attr]
    assert len(set(seeds)) == 5 and seeds == [s.values(k)["disturbance.seed"] for k in range(5)]
    fixed = Study.model_validate({"base": {**gm, "set": {**gm["set"], "disturbance.seed": 9}}, "samples": 2})
    assert fixed.columns == [] and fixed.scenario(1).disturbance.seed == 9  # type: ignore[union-attr]
    off = Study.model_validate({"base": gm, "samples": 2, "vary_seeds": False})
    assert off.columns == [] and off.scenario(1).disturbance.seed == 0  # type: ignore[union-attr]


def test_the_id_is_the_spec_s_and_stable():
    assert EXAMPLE.id == study().id  # written again: the same study (so it resumes)
    assert EXAMPLE.id != study(seed=8).id
    swapped = study(axes=dict(reversed(ISSUE_EXAMPLE["axes"].items())))
    assert swapped.id != EXAMPLE.id  # the axis order is the sample layout


def test_a_study_checked_elsewhere_has_the_id_it_computes_itself():
    """A server defers the value checks to a checker process, which hands back the id with
    them (pickled): the same id as a study checked in place, the digest of its spec, its base
    scenario and the simulation's code."""
    import hashlib
    import pickle

    from sim_core.cache import code_digest
    from studies.spec import DEFER_VALUE_CHECKS

    token = DEFER_VALUE_CHECKS.set(True)
    try:
        deferred = Study.model_validate(ISSUE_EXAMPLE)
    finally:
        DEFER_VALUE_CHECKS.reset(token)
    checked_elsewhere = pickle.loads(pickle.dumps(pickle.loads(pickle.dumps(deferred)).value_check()))
    deferred.adopt(checked_elsewhere)
    h = hashlib.sha256(EXAMPLE.model_dump_json().encode())
    h.update(EXAMPLE.base_scenario().model_dump_json().encode())
    h.update(code_digest().encode())
    assert deferred.id == EXAMPLE.id == h.hexdigest()[:12]


def _errors(spec) -> list[tuple[str, str]]:
    with pytest.raises(ValidationError) as exc:
        Study.model_validate(spec)
    return [(".".join(str(x) for x in e["loc"]), e["msg"]) for e in exc.value.errors()]


@pytest.mark.parametrize(
    "change,loc,words",
    [
        (
            {"axes": {"vehicle.mass_scale.0": {"grid": [1.0, 2.5]}}},
            "axes.vehicle.mass_scale.0.grid.1",
            "less than or equal to 2",
        ),
        (
            {"axes": {"vehicle.mass_scale.0": {"uniform": [0.3, 1.0]}}},
            "axes.vehicle.mass_scale.0.uniform.0",
            "greater than or equal to 0.5",
        ),
        (
            {"axes": {"vehicle.mass_scale.0": {"normal": [1.0, 0.2]}}},
            "axes.vehicle.mass_scale.0.normal.0",
            "greater than or equal to 0.5",
        ),
        (
            {"axes": {"vehicle.mass_scale.0": {"normal": [1.0, 0.1], "clip": [0.9, 2.1]}}},
            "axes.vehicle.mass_scale.0.clip.1",
            "less than or equal to 2",
        ),
        (
            {"axes": {"vehicle.mass_scale.3": {"grid": [1.0]}}},
            "axes.vehicle.mass_scale.3.grid.0",
            "no such field",
        ),
        ({"axes": {"vehicle.wings": {"uniform": [0, 1]}}}, "axes.vehicle.wings.uniform.0", "no such field"),
        (
            {"axes": {"controller.law": {"grid": ["ppc", "pid"]}}},
            "axes.controller.law.grid.1",
            "'ppc' or 'com'",
        ),
        (
            {"axes": {"disturbance.speed": {"uniform": [0.4, 0.1]}}},
            "axes.disturbance.speed.uniform",
            "lo (0.4) must be <= hi",
        ),
        (
            {"axes": {"disturbance.speed": {"normal": [0.2, -1]}}},
            "axes.disturbance.speed.normal.normal.1",
            "greater than or equal to 0",
        ),
        ({"axes": {"disturbance.speed": {"range": [0, 1]}}}, "axes.disturbance.speed", "an axis is"),
        ({"axes": {"disturbance.speed": {"grid": []}}}, "axes.disturbance.speed.grid.grid", "at least 1"),
        ({"base": {"preset": "demo-nothing"}}, "base.preset", "no preset named 'demo-nothing'"),
        (
            {"base": {"preset": "demo-sinusoid", "set": {"duration": -1}}},
            "base.set.duration",
            "greater than 0",
        ),
        (
            {"base": {"preset": "demo-sinusoid", "set": {"funnel.x.ebar_inf": 9}}},
            "base.set.funnel.x.ebar_inf",
            "must be <= ebar0",
        ),
        ({"base": {}}, "base", "exactly one of preset and scenario"),
        ({"samples": 0}, "samples", "greater than or equal to 1"),
        (
            # named under samples, not the whole spec (issue 25 item 11)
            {"samples": 50_000, "axes": {"disturbance.speed": {"grid": [0.1, 0.2, 0.3]}}},
            "samples",
            "at most 100,000",
        ),
        ({"seeds": 3}, "seeds", "Extra inputs"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_field(change, loc, words):
    errors = _errors({**ISSUE_EXAMPLE, **change})
    assert any(where == loc and words in msg for where, msg in errors), errors


def test_a_full_scenario_may_be_the_base():
    s = Study.model_validate(
        {"base": {"scenario": {"duration": 3}}, "axes": {"controller.gains.K2": {"grid": [10, 20]}}}
    )
    assert s.scenario(1).controller.gains.K2 == 20 and s.scenario(1).duration == 3
    assert _errors({"base": {"scenario": {"duration": 9000}}})[0][0] == "base.scenario.duration"


def test_wilson_interval_of_8_of_10():
    # Wilson (1927); 8/10 at 95 %: [0.4902, 0.9433] (Brown, Cai & DasGupta 2001 give the
    # formula; the bounds are also the roots in p of (0.8 - p)^2 = z^2 p (1 - p) / 10, solved
    # below with numpy's polynomial roots, an independent route). Tolerance 1e-12: two
    # closed forms of a few operations each, in doubles.
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=5e-5) and hi == pytest.approx(0.9433, abs=5e-5)  # 4 decimals
    z2 = 1.959963984540054**2
    # (1 + z2/n) p^2 - (2 p_hat + z2/n) p + p_hat^2 = 0
    roots = sorted(np.roots([1 + z2 / 10, -(1.6 + z2 / 10), 0.64]).real)
    assert (lo, hi) == pytest.approx(tuple(roots), abs=1e-12)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    assert wilson(0, 0) == (0.0, 1.0)


def test_summary_counts_held_and_gives_quantiles():
    rows = [
        {"held": k < 8, "end_cause": "completed" if k < 8 else "funnel_exit", "iae_norm": float(k)}
        for k in range(10)
    ]
    s = summarise(rows)
    assert s["samples"] == 10 and s["held"] == 8 and s["fraction_held"] == 0.8
    assert s["fraction_held_ci95"] == list(wilson(8, 10))
    assert s["end_causes"] == {"completed": 8, "funnel_exit": 2}
    q = s["kpis"]["iae_norm"]
    assert q["n"] == 10 and q["min"] == 0 and q["max"] == 9 and q["q50"] == 4.5  # linear interpolation
    assert "settling_e_x" not in s["kpis"]  # no sample has it


def test_a_seed_is_drawn_only_where_the_sample_s_kind_has_one():
    gm = {"preset": "demo-sinusoid", "set": {"disturbance.kind": "gauss-markov"}}
    s = Study.model_validate(
        {"base": gm, "axes": {"disturbance.kind": {"grid": ["gauss-markov", "current"]}}}
    )
    assert "disturbance.seed" in s.values(0) and "disturbance.seed" not in s.values(1)
    assert s.scenario(1).disturbance.kind == "current"


def test_values_valid_alone_but_not_together_make_an_invalid_sample_not_a_crash():
    from studies.engines import run_sample

    # each end of each axis holds with the other at its base value (ebar0 3, ebar_inf 0.8);
    # ebar_inf 2.5 with ebar0 2 does not: ebar_inf must be <= ebar0
    s = Study.model_validate(
        {
            "base": {"preset": "demo-sinusoid", "set": {"duration": 1}},
            "axes": {"funnel.x.ebar0": {"grid": [2.0, 3.0]}, "funnel.x.ebar_inf": {"grid": [0.5, 2.5]}},
        }
    )
    index, values, kpis = run_sample(s.model_dump_json(), 1)
    assert values == {"funnel.x.ebar0": 2.0, "funnel.x.ebar_inf": 2.5}
    assert kpis["status"] == "invalid" and kpis["end_cause"] == "invalid" and kpis["held"] is False
    assert "ebar_inf (2.5) must be <= ebar0 (2.0)" in kpis["reason"]
    assert run_sample(s.model_dump_json(), 0)[2]["status"] == "finished"


def test_an_axis_reaching_a_start_outside_the_funnel_is_a_study_whose_samples_there_are_refused():
    from studies.engines import run_sample

    # demo-sinusoid's x funnel starts at (-5, 3) m around e_x(0) = -2 m: x(0) = 4 is outside.
    # That is the draw's fault, not the spec's: the study is accepted and that sample is
    # stored refused with the Scenario's sentence, the other runs
    s = Study.model_validate(
        {
            "base": {"preset": "demo-sinusoid", "set": {"duration": 1}},
            "axes": {"initial.eta.0": {"grid": [-2.0, 4.0]}},
        }
    )
    refused = run_sample(s.model_dump_json(), 1)[2]
    assert refused["status"] == "invalid" and refused["held"] is False
    assert "e_x = 4 m is outside its funnel" in refused["reason"]
    assert run_sample(s.model_dump_json(), 0)[2]["status"] == "finished"
    # any other refusal at an end still refuses the study, naming the axis
    with pytest.raises(ValidationError, match="initial.eta.0"):
        far = {"initial.eta.0": {"grid": [1e5]}}
        Study.model_validate({"base": {"preset": "demo-sinusoid"}, "axes": far})
