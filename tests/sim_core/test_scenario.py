"""Scenario validation (scenario.py), readable errors (errors.py), presets and overrides."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from sim_core import Scenario
from sim_core.errors import describe
from sim_core.presets import UnknownPreset, load_preset, preset_names, with_overrides


def _errors(data) -> str:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(data)
    return "\n".join(describe(info.value))


# (scenario data, field path the text must name, bound the text must state)
BOUNDED = [
    # every top-level numeric field, both ends
    ({"duration": 0.0}, "duration", "greater than 0"),
    ({"duration": 3601.0}, "duration", "less than or equal to 3600"),
    ({"record_rate": 0.0}, "record_rate", "greater than or equal to 1"),
    ({"record_rate": 1e-9}, "record_rate", "greater than or equal to 1"),
    ({"record_rate": 1001.0}, "record_rate", "less than or equal to 1000"),
    ({"duration": 3600.0, "record_rate": 1000.0}, "duration x record_rate", "2,000,000"),
    ({"name": "n" * 101}, "name", "at most 100 characters"),
    # one or more per nested model
    ({"vehicle": {"m11": 0.0}}, "vehicle.m11", "greater than 0"),
    ({"vehicle": {"m11": 2e5}}, "vehicle.m11", "less than or equal to 100000"),
    ({"vehicle": {"m11": math.nan}}, "vehicle.m11", "less than or equal to 100000"),
    ({"vehicle": {"mass_scale": (1.0, 3.0, 1.0)}}, "vehicle.mass_scale.1", "less than or equal to 2"),
    ({"controller": {"gains": {"K2": 0.0}}}, "controller.gains.K2", "greater than 0"),
    ({"controller": {"gains": {"K2": -1.0}}}, "controller.gains.K2", "greater than 0"),
    ({"controller": {"gains": {"K1": (0.01, 0.0, 4.0)}}}, "controller.gains.K1.1", "greater than 0"),
    ({"controller": {"gains": {"T_d": 20.0}}}, "controller.gains.T_d", "less than or equal to 10"),
    (
        {"controller": {"options": {"approach": "away"}}},
        "controller.options.approach",
        "'toward' or 'literal'",
    ),
    ({"funnel": {"x": {"ebar0": 1.0, "ebar_inf": 2.0}}}, "funnel.x", "ebar_inf (2.0) must be <= ebar0 (1.0)"),
    ({"funnel": {"psi": {"mu": -0.1}}}, "funnel.psi.mu", "greater than or equal to 0"),
    ({"integrator": {"rtol": 0.1}}, "integrator.rtol", "less than or equal to 0.01"),
    ({"integrator": {"rtol": 1e-14}}, "integrator.rtol", "greater than 0.0000000000001"),
    ({"integrator": {"jac_every": 0}}, "integrator.jac_every", "greater than or equal to 1"),
    ({"initial": {"eta": (math.nan, 2.0, 0.0)}}, "initial: eta", "finite and within +-1e4"),
    ({"initial": {"nu": (0.0, math.inf, 0.0)}}, "initial: nu", "finite and within +-1e4"),
    ({"initial": {"theta_hat": -1.0}}, "initial.theta_hat", "greater than or equal to 0"),
    ({"actuators": {"tau_u_max": 0.0}}, "actuators.tau_u_max", "greater than 0"),
    ({"actuators": {"tau_r_max": -5.0}}, "actuators.tau_r_max", "greater than 0"),
    ({"stop": {"funnel_exit": "sometimes"}}, "stop.funnel_exit", "valid boolean"),
    ({"vehicle": {"m12": 1.0}}, "vehicle.m12", "Extra inputs are not permitted"),
]


@pytest.mark.parametrize("data,path,bound", BOUNDED, ids=[f"{p}:{b}"[:60] for _, p, b in BOUNDED])
def test_out_of_bounds_fields_are_named_with_their_bound(data, path, bound):
    text = _errors(data)
    assert path in text, text
    assert bound in text, text


# Inside a discriminated union (reference, disturbance) pydantic puts the tag into the
# location. errors.describe says "drop the union tag pydantic inserts" but keeps it, so the
# text names "reference.paper.speed", a path with_overrides and the CLI's --set refuse.
UNION_BOUNDED = [
    ({"reference": {"kind": "paper", "speed": 100.0}}, "reference.speed", "less than or equal to 10"),
    ({"disturbance": {"kind": "gauss-markov", "sigma": 5.0}}, "disturbance.sigma", "less than or equal to 1"),
]


@pytest.mark.parametrize("data,path,bound", UNION_BOUNDED, ids=["reference", "disturbance"])
def test_union_fields_are_named_by_their_override_path(data, path, bound):
    text = _errors(data)
    assert bound in text
    assert text.startswith(path + ":"), text


@pytest.mark.parametrize("data,path,bound", UNION_BOUNDED, ids=["reference", "disturbance"])
def test_union_fields_are_rejected_with_their_bound(data, path, bound):
    """The bound itself is enforced and stated (whatever the path looks like)."""
    text = _errors(data)
    assert bound in text and path.split(".")[-1] in text


@pytest.mark.parametrize(
    "ref",
    [
        {"kind": "circle", "center": (math.inf, 0.0)},
        {"kind": "figure-eight", "center": (0.0, math.nan)},
        {"kind": "line", "start": (math.nan, 0.0)},
        {"kind": "waypoints", "points": [(0.0, 0.0), (math.inf, 1.0)]},
    ],
    ids=["circle-center", "figure-eight-center", "line-start", "waypoints"],
)
def test_non_finite_reference_coordinates_are_rejected(ref):
    with pytest.raises(ValidationError):
        Scenario.model_validate({"reference": ref})


def test_describe_is_one_line_per_problem():
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate({"duration": -1.0, "controller": {"gains": {"K2": 0.0}}})
    lines = describe(info.value)
    assert lines == [
        "duration: must be greater than 0 (got -1.0)",
        "controller.gains.K2: must be greater than 0 (got 0.0)",
    ]


def test_defaults_are_the_printed_case_1_values():
    sc = Scenario()
    g = sc.controller.gains
    # Section 4.1
    assert g.K1 == (0.01, 0.01, 4.0) and g.K2 == 50.0 and g.K3 == (50.0, 40.0, 50.0, 40.0, 30.0)
    assert (g.Gamma, g.sigma, g.gamma, g.gamma_chi) == (200.0, 0.001, 50.0, 0.1)
    assert g.H == (200.0,) * 3 and g.Omega == (0.01,) * 3
    assert sc.initial.eta == (-2.0, 2.0, 0.0) and sc.initial.m_hat == (200.0, 50.0, 20.0)
    f = sc.funnel
    assert (f.x.ebar0, f.x.ebar_inf, f.x.elow0, f.x.elow_inf, f.x.mu) == (1.0, 0.1, 3.0, 0.1, 0.1)
    assert (f.y.ebar0, f.y.elow0) == (3.0, 1.0)
    assert (f.psi.ebar0, f.psi.ebar_inf, f.psi.elow0, f.psi.elow_inf) == (1.0, 0.04, 0.5, 0.04)
    # NOTES item 3 defaults
    assert (g.delta, g.T_d) == (1.0, 0.05)


@pytest.mark.parametrize("name", preset_names())
def test_presets_round_trip_through_json(name):
    sc = load_preset(name)
    assert sc.name == name
    again = Scenario.model_validate_json(sc.model_dump_json())
    assert again == sc
    assert again.model_dump_json() == sc.model_dump_json()


def test_the_paper_presets_ship():
    names = set(preset_names())
    assert {"paper-case-1", "paper-case-2", "paper-case-1-k2000", "paper-case-1-com"} <= names
    assert load_preset("paper-case-2").vehicle.mass_scale == (1.1, 1.1, 1.1)  # NOTES item 10
    assert load_preset("paper-case-2").disturbance.kind == "paper-50"
    k2000 = load_preset("paper-case-1-k2000").controller.gains
    assert (k2000.K2, k2000.delta) == (2000.0, 0.02)  # NOTES: smallest change that runs 500 s
    with pytest.raises(UnknownPreset):
        load_preset("no-such-preset")


@pytest.mark.parametrize("path", ["controller.gains.K9", "vehicle.mass", "nope", "controller.gains.K2.value"])
def test_with_overrides_rejects_unknown_paths(path):
    with pytest.raises(ValueError) as info:
        with_overrides(Scenario(), {path: 1.0})
    assert not isinstance(info.value, ValidationError)
    assert str(info.value).startswith(f"{path}: no such field")


def test_with_overrides_bad_value_names_the_field():
    with pytest.raises(ValidationError) as info:
        with_overrides(Scenario(), {"controller.gains.K2": "-3"})
    assert describe(info.value) == ["controller.gains.K2: must be greater than 0 (got -3)"]
