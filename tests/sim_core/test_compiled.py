"""The compile step (compiled.py): codes for every tag, and each field in the slot its reader
reads."""

from __future__ import annotations

import math
from typing import get_args, get_type_hints

import numpy as np
import pytest

from sim_core import compiled
from sim_core import integrators as I
from sim_core import layout as L
from sim_core.reference import position_reference
from sim_core.scenario import UNION_TAGS, Integrator, Scenario


def test_every_union_tag_and_method_has_a_code():
    assert set(compiled._REF_KINDS) == UNION_TAGS["reference"]
    assert set(compiled._DIST_KINDS) == UNION_TAGS["disturbance"]
    methods = get_args(Integrator.model_fields["method"].annotation)
    assert set(compiled._METHODS) == set(methods)
    assert sorted(compiled._METHODS.values()) == sorted(
        [I.METHOD_RK4, I.METHOD_DOPRI, I.METHOD_ROS, I.METHOD_AUTO, I.METHOD_BDF]
    )
    for table in (compiled._REF_KINDS, compiled._DIST_KINDS, compiled._METHODS):
        assert len(set(table.values())) == len(table)  # no two tags share a code
    for method in methods:
        sc = Scenario(integrator={"method": method})
        assert compiled.method_code(sc) == compiled._METHODS[method]


T = 3.7  # s, any time off the start


# each kind's position at T from its fields, written out from the reference.py docstring
@pytest.mark.parametrize(
    "ref,expected",
    [
        (
            {"kind": "paper", "speed": 0.3, "amplitude": 7.0, "angular_rate": 0.2},
            (0.3 * T, 7.0 * math.sin(0.2 * T)),
        ),
        (
            {"kind": "circle", "center": (3.0, -4.0), "radius": 20.0, "angular_rate": 0.05, "phase": 0.4},
            (3.0 + 20.0 * math.cos(0.05 * T + 0.4), -4.0 + 20.0 * math.sin(0.05 * T + 0.4)),
        ),
        (
            {
                "kind": "figure-eight",
                "center": (1.0, 2.0),
                "half_width_x": 30.0,
                "half_width_y": 15.0,
                "angular_rate": 0.02,
            },
            (1.0 + 30.0 * math.sin(0.02 * T), 2.0 + 15.0 * math.sin(2 * 0.02 * T)),
        ),
        (
            {"kind": "line", "start": (1.0, 2.0), "speed": 0.7, "course": 2.0},
            (1.0 + 0.7 * math.cos(2.0) * T, 2.0 + 0.7 * math.sin(2.0) * T),
        ),
    ],
    ids=lambda v: v["kind"] if isinstance(v, dict) else "",
)
def test_reference_fields_land_in_the_slots_the_reference_reads(ref, expected):
    # the default start (-2, 2) is outside the funnel around some of these references, which
    # the Scenario refuses; only the reference's slots are read here
    sc = Scenario.from_record({"reference": ref, "disturbance": {"kind": "none"}})
    p, tab = compiled.compile_scenario(sc)
    got = position_reference(T, p, tab)[:2]
    # the same formulas, evaluated in another order at most: a few ulps of ~20 m; distinct
    # field values, so a field written to another kind's or another field's slot fails
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_write_gains_touches_only_the_gain_slots():
    sc = Scenario()
    p, _ = compiled.compile_scenario(sc)
    before = p.copy()
    gains = sc.controller.gains.model_copy(update={"K2": 1234.0, "T_d": 0.02})
    compiled.write_gains(p, gains)
    changed = set(np.flatnonzero(p != before))
    assert changed == {L.P_K2, L.P_TD}


def test_integrator_config_has_the_declared_field_types():
    """One numba specialisation of advance: the record's types do not follow the input's."""
    ig = Integrator.model_validate({"h0": 1, "h_max": 1, "jac_every": 7})  # ints in JSON
    cfg = compiled.integrator_config(ig, I.METHOD_ROS, 123)
    assert isinstance(cfg, I.IntegratorConfig)
    hints = get_type_hints(I.IntegratorConfig)
    assert set(hints) == set(cfg._fields)
    for name in cfg._fields:
        assert type(getattr(cfg, name)) is hints[name], name
    assert (cfg.method, cfg.h0, cfg.jac_every, cfg.max_steps) == (I.METHOD_ROS, 1.0, 7, 123)
    assert cfg.rtol == ig.rtol and cfg.h_stiff == ig.h_stiff
