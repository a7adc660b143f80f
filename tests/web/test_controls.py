"""The gain sliders' scales, marks and read-back; the scenario choices they offer."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Gains
from web import controls
from web.controls import SLIDERS


def test_sliders_cover_every_gain_of_the_issue_and_their_paper_values():
    fields = {s.field for s in SLIDERS}
    assert fields == {"K1", "K2", "K3", "gamma", "gamma_chi", "Gamma", "sigma", "H", "Omega", "delta"}
    assert sum(s.field == "K1" for s in SLIDERS) == 3 and sum(s.field == "K3" for s in SLIDERS) == 5
    for s in SLIDERS:
        assert s.lo <= s.paper <= s.hi, s.label  # the paper's value is on every slider
        assert s.paper == pytest.approx(controls.values_from_gains(Gains())[SLIDERS.index(s)])


def test_wide_ranges_are_log_sliders():
    # a linear K2 slider over 1 .. 5000 would put the paper's 50 in its first 1 % of travel
    for s in SLIDERS:
        if s.lo > 0 and s.hi / s.lo >= 100:
            assert s.log, s.label


@pytest.mark.parametrize("spec", SLIDERS, ids=lambda s: s.label)
def test_marks_are_inside_sorted_and_include_the_paper_value(spec):
    marks = spec.marks()
    lo, hi = spec.bounds
    positions = [p for p, _ in marks]
    assert positions == sorted(positions)
    assert all(lo - 1e-9 <= p <= hi + 1e-9 for p in positions)
    assert (spec.position(spec.paper), "paper") in marks
    # labels far enough apart not to overlap (15 % of the track)
    assert all(b - a > 0.15 * (hi - lo) - 1e-9 for a, b in zip(positions, positions[1:]))


@given(st.sampled_from([s for s in SLIDERS if s.log]), st.floats(0, 1))
def test_log_slider_position_and_value_round_trip_to_4_digits(spec, u):
    lo, hi = spec.bounds
    pos = round(lo + u * (hi - lo), 3)
    v = spec.value(pos)
    assert v == pytest.approx(10.0**pos, rel=5e-4)  # 4 significant digits
    assert spec.position(v) == pytest.approx(pos, abs=1e-3)  # back within one step


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_reads_back_exactly_through_untouched_sliders(name):
    # the log position of 4 is 0.602, whose value is 3.999: an untouched slider gives 4
    gains = load_preset(name).controller.gains
    exact = controls.values_from_gains(gains)
    read = [s.read(s.position(v), v) for s, v in zip(SLIDERS, exact)]
    back = Gains.model_validate({**gains.model_dump(), **controls.gains_from_values(read)})
    assert back == gains


def test_a_moved_slider_reads_its_own_value():
    k2 = next(s for s in SLIDERS if s.field == "K2")
    assert k2.read(k2.position(50.0) + 0.002, 50.0) == pytest.approx(50.23, abs=0.01)
    assert k2.read(3.0, None) == 1000.0


def test_captions_show_the_gain_on_log_sliders():
    k2 = next(s for s in SLIDERS if s.field == "K2")
    assert k2.caption(1200.0) == "K2 = 1200"
    k3_2 = next(s for s in SLIDERS if s.field == "K3" and s.comp == 1)
    assert not k3_2.log and k3_2.caption(40.0) == "K3 2"
    assert [controls.fmt_gain(v) for v in (0.01, 4.0, 0.15, 200.0, 1259.0, 1e-4, 0.0)] == [
        "0.01",
        "4",
        "0.15",
        "200",
        "1259",
        "0.0001",
        "0",
    ]


def test_speeds_span_a_quarter_to_fifty_and_unpaced():
    values = [v for v in controls.SPEEDS.values() if v != "max"]
    assert min(values) == 0.25 and max(values) == 50.0
    assert "max" in controls.SPEEDS.values()


@pytest.mark.parametrize("label", list(controls.DISTURBANCES))
def test_every_disturbance_choice_makes_a_valid_scenario(label):
    base = load_preset("demo-sinusoid")
    dist = controls.DISTURBANCES[label]
    sc = with_overrides(base, {} if dist is None else {"disturbance": dist})
    assert sc.disturbance.kind == (base.disturbance.kind if dist is None else dist["kind"])
    assert math.isfinite(sc.duration)


@pytest.mark.parametrize("spec", SLIDERS, ids=lambda s: s.label)
def test_a_gain_box_shows_its_paper_value_and_its_ends_exactly(spec):
    for v in (spec.paper, spec.lo, spec.hi):
        assert controls.parse_gain(controls.box_text(v)) == v


@given(st.floats(min_value=1e-9, max_value=1e9))
def test_a_gain_box_reads_back_what_it_shows_to_six_digits(v):
    # six significant digits: a relative rounding of at most half a unit in the sixth
    assert math.isclose(controls.parse_gain(controls.box_text(v)), v, rel_tol=5e-6)


def test_a_typed_gain_is_read_as_written_plain_or_scientific():
    # issue 22 item 1: "1e12" became 112 in a number box
    assert controls.parse_gain("1e12") == 1e12
    assert controls.parse_gain(" 1.2E3 ") == 1200.0
    assert controls.parse_gain("0.05") == 0.05
    for bad in ("abc", "1e", "", "nan", "inf"):
        with pytest.raises(ValueError, match="not a"):
            controls.parse_gain(bad)
