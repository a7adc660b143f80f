"""Sensitivity: Sobol indices against functions whose indices are known, the design's rows
run on the study path, the boundary's bisection on a held predicate whose threshold is known,
and bad input refused (naming the field) before anything is stored."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from auv_ppc.cli import main
from sim_core.simulate import simulate_chunked
from studies.engines import run_samples
from studies.kpis import reproducible, sample_kpis
from studies.points import PointSet
from studies.sensitivity import (
    MIN_N,
    SensitivityError,
    bisect,
    check_n,
    from_unit,
    judge,
    min_probe_samples,
    plan_boundary,
    probe_study,
    refused_points,
    run_boundary,
    run_sobol,
    sobol_design,
    sobol_indices,
)
from studies.spec import Study, UniformAxis
from studies.store import StudyStore

pytestmark = pytest.mark.timeout(120)

#: two axes of a 2 s demo-sinusoid (a couple of ms a sample): 64 samples at N = 16
TINY = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 2}},
    "axes": {
        "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]},
        "disturbance.speed": {"uniform": [0.0, 0.5]},
    },
    "seed": 7,
}


class InProcess:
    """The engine protocol in this process: each batch through the engines' own task."""

    workers = 1

    def map(self, spec_json, indices):
        for k in indices:
            yield from run_samples(spec_json, [k])


# --- indices where the answer is known -------------------------------------------------------
#
# Tolerance: each estimate must lie within its own 95 % bootstrap interval of the exact index
# (|S - exact| <= S_conf). With the design and the bootstrap seeded the check is deterministic,
# not a 1-in-20 gamble, and an interval wider than 0.1 fails it, so a wide interval cannot make
# a wrong estimate pass.


def _within(got: dict[str, float], exact: dict[str, float]) -> None:
    for k, want in exact.items():
        conf = got[f"{k}_conf"]
        assert conf < 0.1, (k, got)
        assert abs(got[k] - want) <= conf, (k, got[k], want, conf)


def test_ishigami_indices_match_the_known_ones():
    from SALib.sample import sobol as saltelli

    a, b = 7.0, 0.1
    axis = UniformAxis(uniform=(-math.pi, math.pi))
    problem = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[0.0, 1.0]] * 3}
    u = saltelli.sample(problem, 1024, calc_second_order=False, seed=3)
    x = np.column_stack([from_unit(axis, u[:, j]) for j in range(3)])
    y = np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])
    # the exact indices (Ishigami and Homma 1990): the variance parts of each term
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * math.pi**8 * (1 / 18 - 1 / 50)
    var = v1 + v2 + v13
    got = sobol_indices(["x1", "x2", "x3"], y, seed=3)
    _within(got["x1"], {"S1": v1 / var, "ST": (v1 + v13) / var})
    _within(got["x2"], {"S1": v2 / var, "ST": v2 / var})
    _within(got["x3"], {"S1": 0.0, "ST": v13 / var})


def test_a_linear_model_over_a_uniform_and_a_normal_axis_of_a_study():
    # y = x1 + x2, x1 ~ U[0.7, 1.3] (variance 0.6^2 / 12 = 0.03), x2 ~ N(0.5, 0.1) clipped at
    # 4 sd (variance 0.01 less 1e-6): S1 = ST = each variance over their sum
    study = Study.model_validate(
        {
            "base": TINY["base"],
            "axes": {
                "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]},
                "disturbance.speed": {"normal": [0.5, 0.1]},
            },
        }
    )
    design = sobol_design(study, 1024, seed=5)
    x = np.asarray(design.points, dtype=float)
    assert x.shape == (1024 * 4, 2)
    assert 0.7 <= x[:, 0].min() and x[:, 0].max() <= 1.3
    assert abs(x[:, 1].mean() - 0.5) < 0.01 and abs(x[:, 1].std() - 0.1) < 0.01
    got = sobol_indices(design.columns, x[:, 0] + x[:, 1], seed=5)
    _within(got["vehicle.mass_scale.0"], {"S1": 0.75, "ST": 0.75})
    _within(got["disturbance.speed"], {"S1": 0.25, "ST": 0.25})


def test_the_intervals_are_seeded_by_seed_0_too():
    # SALib's analysis takes a seed of 0 (a study's default) for none: its bootstrap unseeded
    design = sobol_design(Study.model_validate(TINY), MIN_N, 0)
    y = np.asarray(design.points, dtype=float) @ [1.0, 2.0]
    assert sobol_indices(design.columns, y, 0) == sobol_indices(design.columns, y, 0)


def test_a_negative_seed_is_refused():
    with pytest.raises(SensitivityError, match=r"at least 0 \(got -1\)") as err:
        sobol_design(Study.model_validate(TINY), MIN_N, -1)
    assert err.value.field == "--seed"


def test_the_design_is_seeded():
    study = Study.model_validate(TINY)
    one, again, other = (sobol_design(study, 16, s) for s in (1, 1, 2))
    assert one.points == again.points and one.id == again.id
    assert one.points != other.points and one.id != other.id
    assert one.n_samples == 16 * (2 + 2) and one.columns == list(TINY["axes"])


# --- the study path ---------------------------------------------------------------------------


def test_sobol_runs_its_design_on_the_engine_path_stores_it_and_resumes(tmp_path):
    study = Study.model_validate(TINY)
    design = sobol_design(study, MIN_N, seed=7)
    assert refused_points(design) is None
    with StudyStore(tmp_path / "sensitivity.sqlite3") as store:
        got = run_sobol(design, MIN_N, 7, store, InProcess())
        assert got["samples"] == got["ran_now"] == 64 == got["held"] + got["not_held"]
        assert store.count(design.id) == 64
        for kpi in ("min_funnel_margin", "iae_norm"):
            for axis in TINY["axes"]:
                ix = got["indices"][kpi][axis]
                assert all(math.isfinite(ix[k]) for k in ("S1", "S1_conf", "ST", "ST_conf")), ix
        # a stored sample is the Scenario of its row, bit for bit
        values, kpis = store.sample(design.id, 5)
        assert values == design.values(5)
        assert reproducible(kpis) == reproducible(sample_kpis(simulate_chunked(design.scenario(5))))
        again = run_sobol(design, MIN_N, 7, store, InProcess())
    assert again["ran_now"] == 0 and again["indices"] == got["indices"]


def test_a_point_set_is_read_back_from_its_json_as_the_engines_do():
    design = sobol_design(Study.model_validate(TINY), MIN_N, seed=7)
    back = PointSet.model_validate_json(design.model_dump_json())
    assert back.points == design.points and back.id == design.id
    [(index, values, _)] = run_samples(design.model_dump_json(), [3])
    assert index == 3 and values == dict(zip(design.columns, design.points[3]))


def test_the_cli_prints_a_table_on_stderr_and_only_the_json_summary_on_stdout(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(TINY))
    args = ["study", "sobol", str(spec), "--n", "16", "--workers", "1", "--no-progress"]
    assert main([*args, "--data-dir", str(tmp_path / "data")]) == 0
    captured = capsys.readouterr()
    table, summary = captured.err, json.loads(captured.out)  # stdout is JSON alone, as study worst's
    assert "min_funnel_margin:" in table and "iae_norm:" in table and "vehicle.mass_scale.0" in table
    assert summary["samples"] == 64 and summary["N"] == 16 and summary["seed"] == 7
    assert set(summary["indices"]["iae_norm"]["disturbance.speed"]) == {"S1", "S1_conf", "ST", "ST_conf"}
    assert summary["wall_s"] > 0 and (tmp_path / "data" / "sensitivity.sqlite3").exists()


# --- the boundary -----------------------------------------------------------------------------


def test_bisection_converges_to_a_known_threshold_counting_refused_samples_out():
    threshold, tol = 0.3137, 1 / 32

    def probe(delta: float):
        # 80 run, all held up to the threshold, 4 not held beyond; 10 refused everywhere, which
        # would sink every probe if they were counted as not held (80 of 90: lower bound 0.81)
        return judge(delta, [delta], 80 if delta <= threshold else 76, 80, 10)

    found = bisect(probe, 1.0, tol)
    assert found.status == "bracketed" and found.interval is not None
    lo, hi = found.interval
    assert lo <= threshold < hi and hi - lo <= tol and found.boundary == lo
    assert [p.delta for p in found.probes[:2]] == [1.0, 0.0]
    assert len(found.probes) == 2 + 5  # the ends, then log2(1 / tol) midpoints


def test_bisection_ends_at_the_range_or_at_the_nominal():
    assert bisect(lambda d: judge(d, [d], 80, 80, 0), 2.0, 0.1).status == "holds_over_range"
    fails = bisect(lambda d: judge(d, [d], 79, 80, 0), 2.0, 0.1)
    assert fails.status == "fails_at_nominal" and fails.boundary is None and len(fails.probes) == 2


def test_a_probe_needs_73_samples_to_pass_at_all():
    assert min_probe_samples() == 73
    assert judge(0.0, [1.0], 73, 73, 0).passes and not judge(0.0, [1.0], 72, 72, 0).passes


def test_a_probe_is_a_study_of_the_axis_at_both_sides_and_the_others_as_written():
    study = Study.model_validate(TINY)
    plan = plan_boundary(study, "disturbance.speed", samples=80)
    assert (plan.nominal, plan.lo, plan.hi, plan.delta_max) == (0.2, 0.0, 0.5, 0.3)
    assert plan.tol == pytest.approx(0.3 / 32)
    assert plan.values(0.1) == pytest.approx([0.1, 0.3]) and plan.values(0.25) == pytest.approx([0.45])
    probe = probe_study(study, plan, 0.1)
    assert probe.axes["disturbance.speed"].grid == pytest.approx([0.1, 0.3])
    assert probe.axes["vehicle.mass_scale.0"] == study.axes["vehicle.mass_scale.0"]
    assert probe.n_samples == 80


def test_the_boundary_runs_its_probes_as_stored_studies(tmp_path):
    # the initial heading, perturbed from 0: within about 1.2 rad the yaw funnel holds (2 s),
    # beyond it every start is outside the funnel, refused: a probe with nothing run fails
    study = Study.model_validate(
        {
            "base": TINY["base"],
            "axes": {
                "initial.eta.2": {"uniform": [0.0, 1.9]},
                "vehicle.mass_scale.0": {"uniform": [0.9, 1.1]},
            },
        }
    )
    plan = plan_boundary(study, "initial.eta.2", samples=73, tol=0.5)
    with StudyStore(tmp_path / "studies.sqlite3") as store:
        got = run_boundary(study, plan, store, InProcess())
        assert set(store.ids()) == {p["study"] for p in got["probes"]}
        for p in got["probes"]:
            assert p["ran"] + p["refused"] == store.count(p["study"]) == 73
            assert (p["held"], p["ran"]) == ((73, 73) if p["passes"] else (0, 0))
    assert [p["delta"] for p in got["probes"]] == pytest.approx([1.9, 0.0, 0.95, 1.425])
    assert got["status"] == "bracketed" and got["interval"] == pytest.approx([0.95, 1.425])
    assert got["boundary"] == got["interval"][0] and got["samples_run"] == 4 * 73


# --- bad input: the field named, nothing stored -----------------------------------------------


@pytest.mark.parametrize(
    ("axes", "field", "words"),
    [
        ({"disturbance.speed": {"grid": [0.0, 0.2]}}, "axes.disturbance.speed", "Sobol on a grid axis"),
        ({"disturbance.speed": {"uniform": [0.2, 0.2]}}, "axes.disturbance.speed.uniform", r"lo \(0.2\)"),
        ({"disturbance.speed": {"normal": [0.2, 0.0]}}, "axes.disturbance.speed.normal", "less than hi"),
        ({}, "axes", "at least one"),
    ],
)
def test_sobol_refuses_an_axis_without_a_range(axes, field, words):
    study = Study.model_validate({**TINY, "axes": axes})
    with pytest.raises(SensitivityError, match=words) as err:
        sobol_design(study, MIN_N, 0)
    assert err.value.field == field


@pytest.mark.parametrize("n", [0, 8, 24, 100, 2**20])
def test_n_is_a_power_of_two_within_range(n):
    with pytest.raises(SensitivityError, match=r"must be a power of two from 16 to 16384") as err:
        check_n(n, 4)
    assert err.value.field == "--n"


@pytest.mark.parametrize(
    ("axis", "samples", "tol", "field", "words"),
    [
        ("vehicle.mass_scale.1", 80, None, "--axis", "no axis 'vehicle.mass_scale.1'"),
        ("disturbance.speed", 72, None, "--samples", "from 73"),
        ("disturbance.speed", 80, 0.3, "--tol", r"within \(0, 0.3\)"),
        ("disturbance.speed", 80, 0.0, "--tol", "within"),
    ],
)
def test_the_boundary_refuses_bad_options(axis, samples, tol, field, words):
    with pytest.raises(SensitivityError, match=words) as err:
        plan_boundary(Study.model_validate(TINY), axis, samples, tol)
    assert err.value.field == field


def test_the_boundary_is_measured_from_a_nominal_inside_the_range():
    study = Study.model_validate({**TINY, "axes": {"disturbance.speed": {"uniform": [0.3, 0.5]}}})
    with pytest.raises(SensitivityError, match=r"base's value 0.2 .* must lie in") as err:
        plan_boundary(study, "disturbance.speed")
    assert err.value.field == "axes.disturbance.speed"


def _cli_refuses(tmp_path, capsys, spec, args, words):
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    data = tmp_path / "data"
    assert main(["study", *args[:1], str(path), *args[1:], "--data-dir", str(data)]) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert not data.exists()  # nothing stored, not even an empty database


def test_the_cli_refuses_bad_input_before_storing_anything(tmp_path, capsys):
    grid = {**TINY, "axes": {**TINY["axes"], "disturbance.speed": {"grid": [0.0, 0.2]}}}
    _cli_refuses(
        tmp_path, capsys, grid, ["sobol", "--n", "16"], "axes.disturbance.speed: Sobol on a grid axis"
    )
    _cli_refuses(tmp_path, capsys, TINY, ["sobol", "--n", "24"], "--n: must be a power of two from 16")
    _cli_refuses(tmp_path, capsys, TINY, ["boundary", "--axis", "x.y"], "--axis: no axis 'x.y' in the spec")
    _cli_refuses(
        tmp_path, capsys, TINY, ["boundary", "--axis", "disturbance.speed", "--samples", "9"], "--samples"
    )


def test_a_design_with_a_refused_sample_is_refused_with_the_count(tmp_path, capsys):
    # initial offsets reaching beyond the yaw funnel: some rows would start outside it
    offsets = {
        "base": {"preset": "demo-sinusoid", "set": {"duration": 2}},
        "axes": {"initial.eta.0": {"uniform": [-4.75, 2.85]}, "initial.eta.1": {"uniform": [-2.85, 4.75]}},
    }
    refusal = refused_points(sobol_design(Study.model_validate(offsets), MIN_N, 0))
    assert refusal is not None and 0 < refusal.count < refusal.total == 64
    assert "outside its funnel" in refusal.reason
    _cli_refuses(
        tmp_path, capsys, offsets, ["sobol", "--n", "16"], f"{refusal.count} of the 64 Sobol samples"
    )
