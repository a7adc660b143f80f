"""``auv-ppc study worst``: the searched box, seeded searches that find what is worse than the
box's centre, and a worst sample that `study sample` replays bit for bit."""

from __future__ import annotations

import json
import math
import os

import pytest
from pydantic import ValidationError

from studies.spec import Study
from studies.worst import (
    MAX_BUDGET,
    NOT_HELD_OFFSET,
    check_budget,
    find_worst,
    point_study,
    score,
    search_box,
)
from tests.cli import auv_ppc

pytestmark = pytest.mark.timeout(120)

#: 5 s of demo-sinusoid in a current, over a mass factor, its speed and direction: every run
#: holds, a few ms each; the margin falls as the current grows against a heavier vehicle
CURRENT = {
    "base": {
        "preset": "demo-sinusoid",
        "set": {"duration": 5, "disturbance": {"kind": "current", "speed": 0.0, "direction": 0.0}},
    },
    "axes": {
        "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]},
        "disturbance.speed": {"uniform": [0.0, 1.0]},
        "disturbance.direction": {"uniform": [-math.pi, math.pi]},
    },
    "seed": 3,
}
#: the robustness report's initial offsets, 5 s: some starts outside the funnel (refused),
#: some so near its bound that the run stops at once (not held)
OFFSET = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 5}},
    "axes": {
        "initial.eta.0": {"uniform": [-4.75, 2.85]},
        "initial.eta.1": {"uniform": [-2.85, 4.75]},
        "vehicle.mass_scale.1": {"grid": [1.1]},
    },
    "seed": 11,
}


@pytest.fixture(scope="module")
def current():
    return find_worst(Study.model_validate(CURRENT), budget=14)


def test_the_box_is_each_uniform_range_a_normal_clip_or_4_sd_and_a_grid_of_one_fixed():
    study = Study.model_validate(
        {
            "base": {"preset": "demo-sinusoid"},
            "axes": {
                "vehicle.mass_scale.0": {"uniform": [0.8, 1.2]},
                "vehicle.mass_scale.1": {"normal": [1.0, 0.05]},
                "vehicle.mass_scale.2": {"normal": [1.0, 0.1], "clip": [0.9, 1.3]},
                "disturbance.speed": {"grid": [0.2]},
            },
        }
    )
    box = search_box(study)
    assert box.ranges == {
        "vehicle.mass_scale.0": (0.8, 1.2),
        "vehicle.mass_scale.1": (0.8, 1.2),
        "vehicle.mass_scale.2": (0.9, 1.3),
    }
    assert box.fixed == {"disturbance.speed": 0.2}


@pytest.mark.parametrize(
    "axes,field,words",
    [
        ({"disturbance.speed": {"grid": [0.0, 0.5]}}, "axes.disturbance.speed.grid", "a range, not a grid"),
        ({"disturbance.speed": {"uniform": [0.5, 0.5]}}, "axes.disturbance.speed.uniform", "lo < hi"),
        ({"vehicle.mass_scale.0": {"normal": [1.0, 0.0]}}, "axes.vehicle.mass_scale.0.normal.1", "sd > 0"),
        (
            {"vehicle.mass_scale.0": {"normal": [1.0, 0.1], "clip": [1.0, 1.0]}},
            "axes.vehicle.mass_scale.0.clip",
            "lo < hi",
        ),
        ({}, "axes", "at least one uniform or normal axis"),
        ({"disturbance.speed": {"grid": [0.2]}}, "axes", "at least one uniform or normal axis"),
    ],
)
def test_an_axis_that_cannot_be_searched_is_refused_by_name(axes, field, words):
    study = Study.model_validate({"base": {"preset": "demo-sinusoid"}, "axes": axes})
    with pytest.raises(ValidationError) as info:
        search_box(study)
    (err,) = info.value.errors()
    assert ".".join(str(x) for x in err["loc"]) == field and words in err["msg"]


@pytest.mark.parametrize("budget", [0, -3, MAX_BUDGET + 1])
def test_a_budget_outside_its_range_is_refused(budget):
    with pytest.raises(ValueError, match=rf"within 1\.\.{MAX_BUDGET} \(got {budget}\)"):
        check_budget(budget)


def test_a_run_that_did_not_hold_ranks_below_every_held_one_and_a_refused_one_is_none():
    held = {"status": "finished", "end_cause": "completed", "held": True, "min_funnel_margin": 0.01}
    cut = {"status": "diverged", "end_cause": "step_underflow", "held": False, "min_funnel_margin": 0.3}
    exited = {"status": "finished", "end_cause": "funnel_exit", "held": False, "min_funnel_margin": -0.2}
    refused = {"status": "invalid", "end_cause": "invalid", "held": False, "min_funnel_margin": None}
    assert score(held) == 0.01
    assert score(exited) < score(cut) < score(held)
    assert score(cut) == pytest.approx(0.3 - NOT_HELD_OFFSET)
    assert score(refused) is None


def test_the_search_finds_a_lower_margin_than_the_box_centre(current):
    # every run holds here: the margins compared are the runs' own
    centre = current.centre.kpis["min_funnel_margin"]
    for method, search in current.searches.items():
        assert search.evaluations == 14 and search.held == 14, method
        worst = search.worst
        assert worst is not None and worst.kpis["min_funnel_margin"] < centre, method
        assert worst.kpis["min_funnel_margin"] == min(search.history), method


def test_the_same_study_budget_and_seed_give_the_same_points_and_another_seed_others(current):
    again = find_worst(Study.model_validate(CURRENT), budget=14)
    for method in ("cma_es", "random"):
        a, b = current.searches[method], again.searches[method]
        assert a.history == b.history and a.worst.values == b.worst.values, method
    other = find_worst(Study.model_validate(CURRENT), budget=14, seed=4)
    assert other.searches["cma_es"].history != current.searches["cma_es"].history
    assert other.searches["random"].history != current.searches["random"].history


def test_a_point_study_fixes_every_axis_and_keeps_the_spec_seed_draws():
    study = Study.model_validate(CURRENT)
    point = point_study(
        study, {"vehicle.mass_scale.0": 1.25, "disturbance.speed": 0.5, "disturbance.direction": 1.0}
    )
    assert point.n_samples == 1 and point.seed == study.seed
    assert point.values(0) == {
        "vehicle.mass_scale.0": 1.25,
        "disturbance.speed": 0.5,
        "disturbance.direction": 1.0,
    }


# --- the command ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["XDG_DATA_HOME"] = str(tmp_path_factory.mktemp("xdg"))
    e.pop("AUV_PPC_DATA_DIR", None)
    e.pop("AUV_PPC_DASK_SCHEDULER", None)
    return e


@pytest.fixture(scope="module")
def worst(env, tmp_path_factory):
    d = tmp_path_factory.mktemp("worst")
    (d / "offset.json").write_text(json.dumps(OFFSET))
    args = ["study", "worst", "offset.json", "--budget", "8", "--workers", "1", "--no-progress"]
    proc = auv_ppc([*args, "--data-dir", str(d / "data")], env, d)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), proc, d


def test_the_summary_has_both_searches_worst_values_kpis_and_replay(worst):
    report, proc, d = worst
    assert report["budget"] == 8 and report["seed"] == 11 and report["objective"] == "min_funnel_margin"
    assert report["box"] == {"initial.eta.0": [-4.75, 2.85], "initial.eta.1": [-2.85, 4.75]}
    assert report["fixed"] == {"vehicle.mass_scale.1": 1.1}
    assert report["lower"] in ("cma_es", "random", "equal")
    for method in ("cma_es", "random"):
        s = report[method]
        assert s["runs"] == 8 == s["held"] + s["not_held"] + s["refused"]
        w = s["worst"]
        assert set(w["values"]) == {"initial.eta.0", "initial.eta.1", "vehicle.mass_scale.1"}
        assert w["values"]["vehicle.mass_scale.1"] == 1.1
        assert w["outcome"] in ("held", "not_held")
        assert w["min_funnel_margin"] == w["kpis"]["min_funnel_margin"]
        assert "iae_norm" in w["kpis"] and w["kpis"]["status"] != "invalid"
        assert w["replay"] == f"auv-ppc study sample {w['study']} 0 --out worst.csv --data-dir {d / 'data'}"
        assert w["run_command"].startswith("auv-ppc run --preset demo-sinusoid --set duration=5")
        assert f"replay: {w['replay']}" in proc.stderr


def test_the_replay_command_reproduces_the_reported_margin_exactly(worst, env):
    report, _, d = worst
    for method in ("cma_es", "random"):
        w = report[method]["worst"]
        args = w["replay"].split()[1:]  # as printed, less the program's name
        proc = auv_ppc(args, env, d)
        assert proc.returncode == 0, proc.stderr
        replay = json.loads(proc.stdout)
        assert replay["matches_stored"] is True and replay["values"] == w["values"]
        assert replay["kpis"]["min_funnel_margin"] == w["min_funnel_margin"]
        assert (d / "worst.csv").exists()


@pytest.mark.parametrize(
    "spec,args,words",
    [
        (OFFSET, ["--budget", "0"], "--budget: must be a whole number within 1..100000 (got 0)"),
        (OFFSET, ["--budget", "-5"], "--budget: must be a whole number within 1..100000 (got -5)"),
        (
            {**OFFSET, "axes": {"initial.eta.0": {"uniform": [1.0, 1.0]}}},
            ["--budget", "4"],
            "axes.initial.eta.0.uniform: a worst-case search needs lo < hi",
        ),
        (
            {**OFFSET, "axes": {"disturbance.speed": {"grid": [0.0, 0.3]}}},
            ["--budget", "4"],
            "axes.disturbance.speed.grid: a worst-case search needs a range",
        ),
        ({**OFFSET, "axes": {}}, ["--budget", "4"], "axes: a worst-case search needs at least one uniform"),
    ],
)
def test_bad_input_exits_2_naming_the_field_and_stores_nothing(env, tmp_path, spec, args, words):
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    data = tmp_path / "data"
    proc = auv_ppc(["study", "worst", "spec.json", *args, "--data-dir", str(data)], env, tmp_path)
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr
    assert words in proc.stderr and "Traceback" not in proc.stderr
    assert not data.exists()
