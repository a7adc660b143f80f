"""The dashboard's pure parts: funnel region geometry and colour, decimation, wording."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.model import EndCause
from server.replay import stored_view
from sim_core.sampling import thin_rows
from web import columns, geometry, plot_data, refusal, sentences, visits, wording
from web.columns import COL

pos = st.floats(0.01, 100.0)
err = st.floats(-100.0, 100.0)


def row(**values) -> np.ndarray:
    r = np.zeros(len(COL))
    for k, v in values.items():
        r[COL[k]] = v
    return r


def test_funnel_box_spans_minus_elow_to_ebar_around_the_reference():
    r = row(x_d=10.0, y_d=-4.0, ebar_x=1.0, elow_x=3.0, ebar_y=2.0, elow_y=0.5, e_x=0.0, e_y=0.0)
    (cx, cy), (w, h), c = geometry.funnel_box(r)
    # x in (10 - 3, 10 + 1) = (7, 11); y in (-4.5, -2)
    assert (cx - w / 2, cx + w / 2) == pytest.approx((7.0, 11.0))
    assert (cy - h / 2, cy + h / 2) == pytest.approx((-4.5, -2.0))
    assert c == 0.0


@given(e=err, ebar=pos, elow=pos)
def test_closeness_is_in_unit_interval_and_one_exactly_outside(e, ebar, elow):
    c = geometry.funnel_closeness(e, ebar, elow)
    assert 0.0 <= c <= 1.0
    inside = -elow < e < ebar
    if not inside:
        assert c == 1.0
    else:
        bound = ebar if e >= 0 else elow
        assert c == pytest.approx(abs(e) / bound)


@given(x=st.floats(-1e3, 1e3), y=st.floats(-1e3, 1e3), ebar=pos, elow=pos)
def test_vehicle_inside_its_funnel_is_inside_the_box(x, y, ebar, elow):
    r = row(x_d=x, y_d=y, ebar_x=ebar, elow_x=elow, ebar_y=ebar, elow_y=elow, e_x=(ebar - elow) / 2, e_y=0.0)
    (cx, cy), (w, h), c = geometry.funnel_box(r)
    vx, vy = x + r[COL["e_x"]], y
    assert cx - w / 2 - 1e-9 * max(1, abs(x)) <= vx <= cx + w / 2 + 1e-9 * max(1, abs(x))
    assert cy - h / 2 <= vy + 1e-9 * max(1, abs(y)) and vy <= cy + h / 2 + 1e-9 * max(1, abs(y))
    assert c < 1.0


def test_closeness_of_non_finite_error_is_one():
    assert geometry.funnel_closeness(math.nan, 1.0, 1.0) == 1.0
    assert geometry.funnel_closeness(0.5, math.inf, 1.0) == 1.0


def test_colour_runs_green_to_amber_to_red():
    green, amber, red = (
        geometry.closeness_color(0.0),
        geometry.closeness_color(0.5),
        geometry.closeness_color(1.0),
    )
    assert green[1] > green[0] and red[0] > red[1]  # green is green, red is red
    assert amber == (240, 180, 30)
    assert geometry.closeness_color(2.0) == red and geometry.closeness_color(math.nan) == red
    # monotone: redder as the error nears the bound
    greenness = [g - r for r, g, _ in (geometry.closeness_color(c) for c in np.linspace(0, 1, 11))]
    assert greenness == sorted(greenness, reverse=True)


@given(psi=st.floats(-10, 10))
def test_yaw_quaternion_is_unit_and_rotates_x_to_heading(psi):
    w, x, y, z = geometry.yaw_wxyz(psi)
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    # rotate (1, 0, 0) by the quaternion: (cos psi, sin psi, 0)
    vx = 1 - 2 * (y * y + z * z)
    vy = 2 * (x * y + w * z)
    assert (vx, vy) == pytest.approx((math.cos(psi), math.sin(psi)), abs=1e-12)


def test_hull_mesh_is_valid_and_points_along_plus_x():
    v, f = geometry.hull_mesh(length=3.0)
    assert v.ndim == 2 and v.shape[1] == 3 and f.shape[1] == 3
    assert f.min() >= 0 and f.max() < len(v)
    assert v[:, 0].max() == pytest.approx(1.5) and v[:, 0].min() == pytest.approx(-1.5)
    assert v[:, 2].max() > 0.3  # the fin stands up


@given(n=st.integers(0, 5000), window=st.floats(0.5, 200), maxp=st.integers(2, 700))
def test_rolling_window_keeps_newest_within_window_and_bound(n, window, maxp):
    t = np.arange(n) * 0.1
    idx = plot_data.rolling_window(t, window, maxp)
    assert len(idx) <= maxp
    if n:
        assert idx[-1] == n - 1
        assert np.all(np.diff(idx) > 0)
        assert t[idx[0]] >= t[-1] - window - 1e-9
    else:
        assert len(idx) == 0


def test_finite_turns_inf_into_gaps():
    out = plot_data.finite(np.array([1.0, np.inf, -np.inf, np.nan, 2.0]))
    assert out.flags.c_contiguous
    assert out[0] == 1.0 and out[4] == 2.0 and np.isnan(out[1:4]).all()


def test_metrics_table_has_a_column_per_law_human_labels_and_who_did_better():
    md = wording.metrics_table(
        {
            "ppc": {
                "settling_e_x": 12.3456,
                "iae_norm": 2.0,
                "min_funnel_margin": 0.2,
                "settling_e_y": None,
                "max_abs_tau_u": 5e10,
            },
            "com": {
                "settling_e_x": 20.0,
                "iae_norm": 3.0,
                "min_funnel_margin": 0.3,
                "settling_e_y": 8.0,
                "max_abs_tau_u": 4e3,
            },
        }
    )
    lines = md.splitlines()
    assert lines[0] == "| metric | paper (32) | comparison (51) | better |"
    assert "| settling time of e_x (s) | 12.35 | 20 | paper (32) |" in lines
    assert "| integral of ‖e‖ | 2 | 3 | paper (32) |" in lines
    # a margin is better larger; a missing settling time means the error never settled
    assert "| min funnel margin (share of its width) | 0.2 | 0.3 | comparison (51) |" in lines
    assert "| settling time of e_y (s) | – | 8 | comparison (51) |" in lines
    assert "| max \\|tau_u\\| (N) | 5e+10 | 4000 | comparison (51) |" in lines  # pipes escaped
    assert all(len(re.findall(r"(?<!\\)\|", line)) == 5 for line in lines)  # four cells a row
    assert "press Run" in wording.metrics_table({})


def test_metrics_table_of_one_law_has_no_better_column():
    lines = wording.metrics_table({"ppc": {"settling_e_x": 1.0}}).splitlines()
    assert lines[0] == "| metric | paper (32) |"
    assert all(len(re.findall(r"(?<!\\)\|", line)) == 3 for line in lines)


@given(a=st.one_of(st.none(), st.floats(0, 1e6)), b=st.one_of(st.none(), st.floats(0, 1e6)))
def test_better_of_is_antisymmetric(a, b):
    fwd = wording.better_of({"ppc": a, "com": b}, "lower")
    rev = wording.better_of({"com": b, "ppc": a}, "lower")
    assert fwd == rev
    if a is not None and b is not None and a != b:
        assert fwd == ("ppc" if a < b else "com")
        assert wording.better_of({"ppc": a, "com": b}, "higher") == ("com" if a < b else "ppc")


def test_demo_mode_is_on_for_the_first_visit_only_unless_asked():
    assert visits.visits_after_load(None) == 1
    assert visits.visits_after_load("1") == 2 and visits.visits_after_load("junk") == 1
    assert visits.demo_on(None, None)  # no cookies kept: demo
    assert visits.demo_on("1", None)  # the first page load stored 1
    assert not visits.demo_on("2", None)
    assert visits.demo_on("7", "1") and not visits.demo_on("1", "0")  # ?demo= wins
    # a presenter's server (issue 22 item 8: a rehearsal's visit turned demo mode off)
    assert visits.demo_on("2", None, "always") and visits.demo_on("9", None, "always")
    assert not visits.demo_on("9", "0", "always")  # the visitor's own choice still wins
    assert not visits.demo_on(None, None, "never") and visits.demo_on("5", "1", "never")


def test_sway_divergence_suggests_the_smallest_fix_that_holds():
    # decided from the machine-readable end cause, whatever the sentence says
    assert sentences.suggested_fix(EndCause.SWAY_MISMATCH) == {"K2": 1200.0, "delta": 0.02}
    assert sentences.suggested_fix(EndCause.COMPLETED) is None
    assert sentences.suggested_fix(EndCause.FUNNEL_EXIT) is None
    assert sentences.suggested_fix(None) is None  # still live
    assert "K2 = 1200 with delta = 0.02" in sentences.fix_sentence(sentences.SWAY_FIX)


def test_the_fix_sentence_names_the_button_above_it_and_demo_mode_drops_the_notes_pointer():
    expert, plain = (
        sentences.fix_sentence(sentences.SWAY_FIX),
        sentences.fix_sentence(sentences.SWAY_FIX, plain=True),
    )
    assert expert.startswith("**Try the fix** sets") and "K2 = 1200 with delta = 0.02" in expert
    # demo mode: the button, no gains' names (they are under Details, issue 22 item 9)
    assert plain.startswith("**Try the fix** changes the controller's settings") and "K2" not in plain
    assert "docs/reproduction" in expert and "docs/reproduction" not in plain
    assert "Run" in plain and "grid" not in plain  # what to do next, without the study's jargon


def test_run_label_names_time_scenario_law_outcome_and_id():
    record = {
        "id": "abc",
        "created": 0.0,
        "status": "diverged",
        "t_end": 24.26,
        "scenario": {"name": "paper-case-1", "controller": {"law": "ppc"}, "duration": 500},
        "options": {},
        "group": None,
    }
    label = wording.run_label(stored_view(record, []))
    assert label == "01-01 00:00:00 · Paper, Case 1 (printed gains) · paper (32) · diverged at 24.3 s · abc"


def test_a_run_whose_gains_changed_mid_run_says_so_in_history_and_results():
    # issue 22 item 5: a run changed to K2 = 1200 mid-run read as a plain "paper (32) · finished"
    from web import status

    events = [
        {"t": 12.34, "type": "pause"},
        {"t": 12.34, "type": "set_gains", "changes": {"K2": 1200.0}},
    ]
    record = {
        "id": "abc",
        "created": 0.0,
        "status": "finished",
        "t_end": 250.0,
        "scenario": {"name": "paper-case-1", "controller": {"law": "ppc"}, "duration": 500},
        "options": {},
        "group": None,
        "events": events,
    }
    label = wording.run_label(stored_view(record, []))
    assert label == (
        "01-01 00:00:00 · Paper, Case 1 (printed gains) · paper (32) · finished at 250.0 s"
        " · changed mid-run: K2 = 1200 at 12.3 s · abc"
    )
    many = events + [{"t": 40.0, "type": "set_gains", "changes": {"K2": 500.0, "K1": [0.1, 0.1, 4.0]}}]
    assert wording.midrun_changes(many) == (
        "changed mid-run: K2 = 1200 at 12.3 s, K2 = 500 at 40.0 s and 1 more"
    )
    assert wording.midrun_changes([{"t": 1.0, "type": "pause"}]) == ""

    class T:  # what status.results reads of a Track
        law, run_id, metrics = "ppc", "abc", {}
        links = type("L", (), {"data_csv": "c", "data_json": "j"})()

    track = T()
    track.events = events  # type: ignore[attr-defined]
    table, _ = status.results([track], "Demo: sinusoid in a cross current")  # type: ignore[list-item]
    assert table.startswith(
        "**Demo: sinusoid in a cross current**  \npaper (32): changed mid-run: K2 = 1200 at 12.3 s\n\n"
    )


def test_status_sentences_say_what_happened_in_words():
    s = sentences.status_sentence("diverged", "e_y left its funnel at t = 5.75 s", 5.75)
    assert s == "The paper's law lost the vehicle: e_y left its funnel at t = 5.75 s."
    assert "funnel bound" in sentences.status_sentence("diverged", None, 5.75)
    assert "held all three errors" in sentences.status_sentence("finished", None, 250.0, "com")
    assert sentences.status_sentence("finished", None, 250.0, "com").startswith("The comparison law")
    assert sentences.status_sentence("cancelled", None, 3.0) == "Stopped at t = 3.00 s."
    # the comparison law is not stopped at its funnels: a run of it that went to its end
    # with its errors out of them is not said to have held them (its minimum margin < 0)
    out = sentences.status_sentence("finished", None, 500.0, "com", margin=-3.2)
    assert out.startswith("The comparison law ran to the end at t = 500.00 s")
    assert "left their funnels" in out and "-3.20" in out and "held" not in out
    assert "held all three" in sentences.status_sentence("finished", None, 500.0, "com", margin=0.2)
    assert "held all three" in sentences.status_sentence("finished", None, 500.0, "com", margin=None)


def test_preset_labels_name_shipped_presets():
    from sim_core.presets import preset_names

    assert set(wording.PRESET_LABELS) <= set(preset_names())
    assert next(iter(wording.PRESET_LABELS)) == "demo-sinusoid"


def test_reference_path_of_the_circle_demo_is_a_circle():
    from sim_core.presets import load_preset

    path = geometry.reference_path(load_preset("demo-circle"), n=400)
    assert path.shape == (400, 2) and np.isfinite(path).all()
    centre = (path.min(axis=0) + path.max(axis=0)) / 2  # 1.1 laps: the mean is off-centre
    r = np.hypot(*(path - centre).T)
    assert r == pytest.approx(np.full(400, 20.0), rel=0.02)  # the preset's 20 m circle


def test_a_scenarios_reference_path_is_computed_once_and_is_the_same_to_the_bit():
    # issue 20: each tab computed its scenario's 1,000-point path as it opened and at each
    # Run (125 ms of the event loop); 50 tabs of the same preset now share one
    from sim_core.compiled import compile_scenario
    from sim_core.presets import load_preset, with_overrides
    from sim_core.reference import position_reference

    sc = load_preset("demo-circle")
    path = geometry.reference_path(sc, n=300)
    assert geometry.reference_path(load_preset("demo-circle"), n=300) is path
    assert not path.flags.writeable  # shared: no tab may change it
    p, tab = compile_scenario(sc)
    direct = np.array([position_reference(t, p, tab)[:2] for t in np.linspace(0.0, sc.duration, 300)])
    assert np.array_equal(path, direct)
    other = geometry.reference_path(with_overrides(sc, {"duration": sc.duration / 2}), n=300)
    assert not np.array_equal(other, path) and np.array_equal(other[0], path[0])


@given(n=st.integers(0, 3000), m=st.integers(2, 500))
def test_thin_rows_keeps_ends_order_and_bound(n, m):
    rows = np.arange(n, dtype=float)[:, None] * np.ones((1, 3))
    out = thin_rows(rows, m)
    assert len(out) == n if n <= m else len(out) <= m
    if n:
        assert out[0, 0] == 0 and out[-1, 0] == n - 1
        assert np.all(np.diff(out[:, 0]) > 0)
    if n <= m:
        assert len(out) == n


def test_event_lines_say_what_changed_and_when():
    assert (
        wording.event_line(
            {"type": "set_gains", "t": 12.3456, "changes": {"K2": 1200.0, "K1": [0.1, 0.1, 0.15]}}
        )
        == "t = 12.35 s: K2 = 1200; K1 = 0.1, 0.1, 0.15"
    )
    assert wording.event_line({"type": "pause", "t": 3.0}) == "t = 3.00 s: paused"
    assert (
        wording.event_line({"type": "speed", "t": 3.0, "speed": "max"})
        == "t = 3.00 s: speed as fast as possible"
    )
    assert wording.event_line({"type": "speed", "t": 3.0, "speed": 0.25}) == "t = 3.00 s: speed 0.25x"
    log = wording.event_log([{"type": "pause", "t": float(i)} for i in range(8)], last=6)
    assert log.startswith("**Events** (2 earlier not shown)") and log.count("\n- ") == 6
    assert wording.event_log([]) == ""


def test_robust_limit_keeps_a_spike_off_the_chart_and_fits_the_rest():
    rng = np.random.default_rng(0)
    chatter = rng.uniform(-5e3, 5e3, 6000)
    tau = np.r_[1e10, -3e9, chatter]  # the first milliseconds' spike, then chatter
    limit, peak = plot_data.robust_limit(tau)
    assert peak == 1e10
    assert 4.9e3 <= limit <= 5e3 * 1.25  # holds the chatter, with its headroom
    # no spike (the demos: a start twice the rest): the range holds everything
    start = np.r_[395.0, chatter * 200 / 5e3]
    limit, peak = plot_data.robust_limit(start)
    assert peak == 395.0 and limit == pytest.approx(395.0 * 1.25)
    assert plot_data.robust_limit(np.array([np.nan])) == (1.0, 0.0)
    assert plot_data.robust_limit(np.zeros(5)) == (1.0, 0.0)


@given(st.lists(st.floats(-1e12, 1e12), min_size=1, max_size=200))
def test_robust_limit_either_holds_everything_or_says_it_does_not(values):
    limit, peak = plot_data.robust_limit(np.array(values))
    assert limit > 0
    assert peak == pytest.approx(max(abs(v) for v in values))
    if peak > limit:  # clipped: the peak is far above the typical value
        assert peak > 4.0 * limit / 1.25 * (1 - 1e-12)


def _funnel_row(e=(0.0, 0.0, 0.0), ebar=(1.0, 1.0, 0.5), elow=(1.0, 0.5, 0.5)):
    row = np.zeros(len(columns.COL))
    for k, axis in enumerate(("x", "y", "psi")):
        row[columns.COL[f"e_{axis}"]] = e[k]
        row[columns.COL[f"ebar_{axis}"]] = ebar[k]
        row[columns.COL[f"elow_{axis}"]] = elow[k]
    row[columns.COL["x_d"]], row[columns.COL["y_d"]] = 10.0, -5.0
    return row


def test_funnel_edges_are_bars_on_the_bounds_around_the_reference():
    edges = geometry.funnel_edges(_funnel_row(e=(0.5, 0.0, 0.0)), thickness=0.1)
    (cx0, _), (tx, hy), c0 = edges[0]  # FUNNEL_EDGES[0]: x's upper bound, x_d + ebar_x
    assert cx0 == pytest.approx(11.0) and tx == pytest.approx(0.1) and hy == pytest.approx(1.6)
    assert edges[1][0][0] == pytest.approx(9.0)
    assert edges[2][0][1] == pytest.approx(-4.0) and edges[3][0][1] == pytest.approx(-5.5)
    assert edges[2][1][0] == pytest.approx(2.1)
    assert c0 == pytest.approx(0.5) and edges[1][2] == 0.0


def test_side_closeness_and_the_offending_bound():
    assert geometry.side_closeness(0.5, 1.0, 2.0, +1) == pytest.approx(0.5)
    assert geometry.side_closeness(0.5, 1.0, 2.0, -1) == 0.0
    assert geometry.side_closeness(-1.0, 1.0, 2.0, -1) == pytest.approx(0.5)
    assert geometry.side_closeness(float("nan"), 1.0, 1.0, 1) == 1.0
    assert geometry.offending_bound(_funnel_row(e=(0.2, -0.49, 0.1))) == ("y", -1)
    assert geometry.offending_bound(_funnel_row(e=(0.2, 0.1, 0.6))) == ("psi", 1)


def test_half_width_text():
    assert wording.half_width_text(0.8, 0.8, "m") == "±0.80 m"
    assert wording.half_width_text(3.0, 5.0, "m") == "+3.00 / −5.00 m"
    assert wording.half_width_text(float("inf"), 1.0, "m") == "? m"


def test_heading_rays_bound_the_allowed_heading_at_the_vehicle():
    row = _funnel_row(ebar=(1, 1, 0.3), elow=(1, 1, 0.2))
    row[columns.COL["x"]], row[columns.COL["y"]], row[columns.COL["psi_alpha"]] = 1.0, 2.0, 0.5
    (lo_mid, lo), (hi_mid, hi) = geometry.heading_rays(row, radius=3.0)
    assert lo == pytest.approx(0.3) and hi == pytest.approx(0.8)
    assert hi_mid == pytest.approx((1.0 + 1.5 * math.cos(0.8), 2.0 + 1.5 * math.sin(0.8)))


def test_every_end_cause_has_a_plain_sentence_without_jargon():
    for cause in EndCause:
        text = sentences.plain_end(cause, 12.3, "com")
        assert text and text[0].isupper() and text.endswith("."), cause
        for jargon in ("(51)", "(32)", "zbar", "X_d2", "funnel", "K2", "NaN"):
            assert jargon not in text, (cause, text)
    # a completed run whose errors left their funnels: not "kept ... inside every bound"
    out = sentences.plain_end(EndCause.COMPLETED, 500.0, "com", margin=-0.5)
    assert out == (
        "The standard controller made it to the end, but the vehicle did not stay inside the "
        "promised bounds: it was not built to keep them."
    )
    for jargon in ("(51)", "(32)", "funnel", "margin"):
        assert jargon not in out
    assert "inside every promised bound" in sentences.plain_end(EndCause.COMPLETED, 500.0, "com", margin=0.3)
    assert sentences.left_funnel(0.0) and sentences.left_funnel(-1e-9) and not sentences.left_funnel(1e-9)
    assert not sentences.left_funnel(None) and not sentences.left_funnel(float("nan"))
    assert sentences.plain_end(EndCause.SWAY_MISMATCH, 5.75, "ppc") == (
        "The new controller lost the vehicle after 6 seconds: it asked for a sideways speed the "
        "vehicle did not follow, a gap larger than it can absorb."
    )
    assert sentences.plain_end(None, 1.0) is None and sentences.plain_end("nonsense", 1.0) is None


def test_scenario_label_says_a_run_is_modified_and_how():
    from sim_core.presets import load_preset, with_overrides

    sc = load_preset("paper-case-1")
    assert wording.scenario_label(sc) == "Paper, Case 1 (printed gains)"
    fixed = with_overrides(sc, {"controller.gains.K2": 1200, "controller.gains.delta": 0.02})
    # issue 22 item 6: no longer named after the printed gains it does not use
    assert wording.scenario_label(fixed) == "Paper, Case 1, modified: K2 = 1200, delta = 0.02"
    # a change that is not of the gains keeps the preset's name whole
    longer = with_overrides(sc, {"duration": 100.0})
    assert wording.scenario_label(longer) == "Paper, Case 1 (printed gains), modified: duration = 100"
    # the comparison law of a compare pair is the same scenario, said apart
    assert (
        wording.scenario_label(with_overrides(sc, {"controller.law": "com"}))
        == "Paper, Case 1 (printed gains)"
    )
    assert wording.scenario_label(fixed.model_dump(mode="json")).endswith("modified: K2 = 1200, delta = 0.02")


# --- honest inputs ----------------------------------------------------------------------------


def _refused(over: dict):
    from pydantic import ValidationError

    from sim_core.presets import load_preset, with_overrides

    with pytest.raises(ValidationError) as info:
        with_overrides(load_preset("demo-sinusoid"), over)
    return refusal.refusal(info.value)


def test_the_range_a_field_allows_is_read_from_the_scenario_model():
    assert refusal.allowed_range(["duration"]) == "more than 0 and at most 3,600"
    assert refusal.allowed_range(["funnel", "x", "mu"]) == "at least 0 and at most 100"
    # a tuple element's own bounds (K1's entries are positive, at most 1e6)
    assert refusal.allowed_range(["controller", "gains", "K1", 0]) == "more than 0 and at most 1,000,000"
    assert refusal.allowed_range(["controller", "gains", "K3", "1"]) == "at least 0 and at most 1,000,000"
    assert refusal.allowed_range(["initial", "eta", 0]) is None  # no bounds of its own
    assert refusal.allowed_range(["no_such_field"]) is None


@pytest.mark.parametrize(
    "over, said",
    [
        ({"duration": -3.0}, "duration: must be more than 0 and at most 3,600 (got -3.0)"),
        ({"duration": 99999.0}, "duration: must be more than 0 and at most 3,600 (got 99999.0)"),
        ({"funnel.y.mu": 500.0}, "funnel.y.mu: must be at least 0 and at most 100 (got 500.0)"),
        (
            {"controller.gains.K2": -1.0},
            "controller.gains.K2: must be more than 0 and at most 1,000,000 (got -1.0)",
        ),
    ],
)
def test_an_entry_out_of_its_range_is_told_with_the_range_allowed(over, said):
    out_of_range, _ = _refused(over)
    assert said in out_of_range


def test_a_refusal_that_is_not_a_range_is_told_apart_in_the_models_words():
    out_of_range, other = _refused({"funnel.x.ebar_inf": 5.0})
    assert out_of_range == []
    assert other == ["funnel.x: ebar_inf (5.0) must be <= ebar0 (3.0)"]


@pytest.mark.parametrize(
    ("n", "text"),
    [
        (1, "1st"),
        (2, "2nd"),
        (3, "3rd"),
        (4, "4th"),
        (11, "11th"),
        (12, "12th"),
        (13, "13th"),
        (21, "21st"),
        (102, "102nd"),
    ],
)
def test_ordinal(n, text):
    assert sentences.ordinal(n) == text


def test_a_queued_run_is_told_its_place_and_wait_in_plain_words():
    assert "**2nd in line**, about 10 s" in sentences.queue_sentence(2, 10.2)
    assert "about 3 min" in sentences.queue_sentence(5, 180.0)
    assert "in a moment" in sentences.queue_sentence(1, 0.3)
    assert "paused or run as fast as possible" in sentences.queue_sentence(3, None)


def test_the_sideways_words_are_plain_in_demo_mode_and_name_v_x_d2_and_k2_in_expert_mode():
    plain = wording.sway_text(0.034, -49.76, 50.0, plain=True)
    assert plain == "Sideways: 100% of what the controller can absorb"
    for jargon in ("X_d2", "K2", "v =", "m/s"):
        assert jargon not in plain
    assert wording.sway_text(0.034, -49.76, 50.0, plain=False) == (
        "v = 0.034, X_d2 = -49.7 m/s: |X_d2 - v| is 100% of K2 = 50"
    )
    assert wording.sway_share(-25.0, 50.0) == 0.5 and math.isnan(wording.sway_share(1.0, float("nan")))
