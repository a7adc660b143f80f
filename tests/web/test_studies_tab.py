"""The Studies tab (web.studies_tab): its maps from numbers, and the tab driving a real
StudyService (real engine processes) on an event loop of its own, as the dashboard does.
The browser's view of it is tests/web/test_browser_studies.py."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from server.studies import StudyService
from sim_core.scenario import Scenario
from tests.server.conftest import test_settings, wait_for
from web import studies_tab, study_inputs, study_maps
from web.study_inputs import GRID, NO_AXIS, UNIFORM
from web.study_maps import (
    HELD_RGB,
    NOT_HELD_RGB,
    bin_edges,
    grid_edges,
    heat_map,
    scatter_data,
)
from web.study_panel import NO_CELL

pytestmark = pytest.mark.timeout(180)


# --- the maps -------------------------------------------------------------------------------


def test_grid_edges_fall_halfway_between_the_values():
    np.testing.assert_allclose(grid_edges([0.0, 0.2, 0.4]), [-0.1, 0.1, 0.3, 0.5])
    np.testing.assert_allclose(grid_edges([1.0]), [0.5, 1.5])  # one value: a unit cell
    np.testing.assert_allclose(bin_edges(0.0, 1.0, 4), [0.0, 0.25, 0.5, 0.75, 1.0])


def test_the_heat_map_colours_each_cell_by_its_fraction_held():
    x_edges, y_edges = grid_edges([0.0, 1.0]), grid_edges([0.0, 1.0])
    # (0, 0) held twice, (1, 0) not held, (0, 1) held once and not once, (1, 1) no sample
    xs = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    ys = np.array([0.0, 0.0, 0.0, 1.0, 1.0])
    held = np.array([1.0, 1.0, 0.0, 1.0, 0.0])
    mean, img = heat_map(xs, ys, held, x_edges, y_edges, held=True)
    assert mean[0, 0] == 1.0 and mean[0, 1] == 0.0 and mean[1, 0] == 0.5 and np.isnan(mean[1, 1])
    cell = img.shape[0] // 2
    assert img.shape == (2 * cell, 2 * cell, 3) and img.dtype == np.uint8

    def centre(row: int, col: int) -> np.ndarray:  # row 0 at the top: axis 2 upwards
        return img[row * cell + cell // 2, col * cell + cell // 2].astype(float)

    np.testing.assert_allclose(centre(1, 0), HELD_RGB, atol=1)  # bottom left: held
    np.testing.assert_allclose(centre(1, 1), NOT_HELD_RGB, atol=1)  # bottom right: not held
    np.testing.assert_allclose(centre(0, 0), (HELD_RGB + NOT_HELD_RGB) / 2, atol=1)  # half
    np.testing.assert_allclose(centre(0, 1), [215, 215, 215])  # no sample: grey
    assert (img[0, :] == 255).all()  # a white line between cells


def test_a_kpi_map_spans_its_range_and_skips_samples_without_a_value():
    edges = grid_edges([0.0, 1.0])
    mean, img = heat_map(
        np.array([0.0, 1.0, 1.0]),
        np.array([0.0, 0.0, 1.0]),
        np.array([2.0, 4.0, np.nan]),
        edges,
        edges,
        held=False,
    )
    assert mean[0, 0] == 2.0 and mean[0, 1] == 4.0 and np.isnan(mean[1, 1])
    cell = img.shape[0] // 2
    low = img[cell + cell // 2, cell // 2].astype(float)
    high = img[cell + cell // 2, cell + cell // 2].astype(float)
    np.testing.assert_allclose(low, study_maps.LOW_RGB, atol=1)
    np.testing.assert_allclose(high, study_maps.HIGH_RGB, atol=1)


def test_scatter_data_sorts_by_the_axis_and_splits_held_from_not():
    x, held_y, other_y = scatter_data(
        np.array([0.3, 0.1, 0.2]), np.array([3.0, 1.0, 2.0]), np.array([True, False, True])
    )
    np.testing.assert_array_equal(x, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(held_y, [np.nan, 2.0, 3.0])
    np.testing.assert_array_equal(other_y, [1.0, np.nan, np.nan])


def test_the_cells_to_replay_read_as_the_map_and_each_plays_its_worst_sample():
    # issue 22 item 13: a click on a cell replays its sample (viser's images take no clicks:
    # the cells are listed under the map)
    study = study_inputs.study_spec(
        "demo-sinusoid",
        3.0,
        [("disturbance.speed", GRID, (0.0, 0.2), 2), ("vehicle.mass_scale.0", GRID, (0.8, 1.2), 2)],
        2,
        0,
    )
    assert study.n_samples == 8  # 2 x 2 points, 2 draws each
    at = {(0.0, 0.8): (0, 1), (0.0, 1.2): (2, 3), (0.2, 0.8): (4, 5), (0.2, 1.2): (6, 7)}
    margins = [0.3, 0.1, 0.2, 0.25, -0.1, 0.4, 0.5, 0.6]
    samples = {
        k: (
            {"disturbance.speed": x, "vehicle.mass_scale.0": y},
            {"held": margins[k] > 0, "min_funnel_margin": margins[k]},
        )
        for (x, y), ks in at.items()
        for k in ks
    }
    cells = study_maps.cells(study, samples, "min_funnel_margin")
    # the map's top row (mass 1.2) first, each row left to right; the lowest margin of each
    assert [c.line for c in cells] == [
        "disturbance.speed = 0, vehicle.mass_scale.0 = 1.2: 0.23 (sample 2, the worst of 2)",
        "disturbance.speed = 0.2, vehicle.mass_scale.0 = 1.2: 0.55 (sample 6, the worst of 2)",
        "disturbance.speed = 0, vehicle.mass_scale.0 = 0.8: 0.2 (sample 1, the worst of 2)",
        "disturbance.speed = 0.2, vehicle.mass_scale.0 = 0.8: 0.15 (sample 4, the worst of 2)",
    ]
    held = study_maps.cells(study, samples, "held")
    assert (
        held[3].line
        == "disturbance.speed = 0.2, vehicle.mass_scale.0 = 0.8: held 1 of 2 (sample 4, the worst of 2)"
    )
    # a KPI whose highest is the worst: the cell plays its highest
    iae = {k: (v, {"iae_norm": float(k)}) for k, (v, _) in samples.items()}
    assert [c.sample for c in study_maps.cells(study, iae, "iae_norm")] == [3, 7, 1, 5]
    assert study_maps.outcome(study, samples, "held").cells == held


def test_a_refused_sample_is_in_no_fraction_and_the_map_counts_it_apart():
    # issue 23 item 1: a sample refused (not run: a start outside its funnel) was drawn and
    # counted as not held; it is now in no cell's fraction and no series, and counted apart
    study = study_inputs.study_spec(
        "demo-sinusoid",
        3.0,
        [("disturbance.speed", GRID, (0.0, 0.2), 2), ("vehicle.mass_scale.0", GRID, (0.8, 1.2), 2)],
        2,
        0,
    )
    ran = {"status": "finished", "end_cause": "completed", "min_funnel_margin": 0.2}
    refused = {"status": "invalid", "end_cause": "invalid", "held": False, "min_funnel_margin": None}
    at = {(0.0, 0.8): (0, 1), (0.0, 1.2): (2, 3), (0.2, 0.8): (4, 5), (0.2, 1.2): (6, 7)}
    kpis = {0: {**ran, "held": True}, 1: refused, 2: refused, 3: refused}
    kpis |= {4: {**ran, "held": True}, 5: {**ran, "held": False}, 6: {**ran, "held": True}}
    kpis[7] = {**ran, "held": True}
    samples = {
        k: ({"disturbance.speed": x, "vehicle.mass_scale.0": y}, kpis[k])
        for (x, y), ks in at.items()
        for k in ks
    }
    lines = {c.line.split(":")[0]: c.line for c in study_maps.cells(study, samples, "held")}
    assert lines["disturbance.speed = 0, vehicle.mass_scale.0 = 0.8"].startswith(
        "disturbance.speed = 0, vehicle.mass_scale.0 = 0.8: held 1 of 1 run, 1 refused (sample 0"
    )
    assert lines["disturbance.speed = 0, vehicle.mass_scale.0 = 1.2"].startswith(
        "disturbance.speed = 0, vehicle.mass_scale.0 = 1.2: 2 refused (not run)"
    )
    assert study_maps.kpi_of(refused, "held") != study_maps.kpi_of(refused, "held")  # NaN: no value
    shown = study_maps.outcome(study, samples, "held")
    assert shown is not None and "3 samples refused (not run" in shown.caption
    # the cell of one held and one refused sample is all green, the one of two refused grey
    xs = np.array([samples[k][0]["disturbance.speed"] for k in sorted(samples)])
    ys = np.array([samples[k][0]["vehicle.mass_scale.0"] for k in sorted(samples)])
    values = np.array([study_maps.kpi_of(samples[k][1], "held") for k in sorted(samples)])
    edges = grid_edges([0.0, 0.2]), grid_edges([0.8, 1.2])
    mean, _ = heat_map(xs, ys, values, edges[0], edges[1], held=True)
    assert mean[0, 0] == 1.0 and np.isnan(mean[1, 0]) and mean[0, 1] == 0.5
    # one axis: a refused sample is in neither series (it has no value)
    one = study_inputs.study_spec("demo-sinusoid", 3.0, [("disturbance.speed", GRID, (0.0, 0.2), 2)], 1, 0)
    two = {0: ({"disturbance.speed": 0.0}, {**ran, "held": True}), 1: ({"disturbance.speed": 0.2}, refused)}
    scatter = study_maps.outcome(one, two, "held")
    assert scatter is not None and scatter.scatter is not None
    _, held_y, other_y = scatter.scatter
    assert list(np.isfinite(held_y)) == [True, False] and not np.isfinite(other_y).any()
    assert "1 sample refused (not run" in scatter.caption


# --- the tab on a real service ----------------------------------------------------------------


@pytest.fixture
def loop() -> Iterator[asyncio.AbstractEventLoop]:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    yield loop
    loop.call_soon_threadsafe(loop.stop)
    thread.join(10)
    loop.close()


def on(loop, coro, timeout: float = 60.0):
    return asyncio.run_coroutine_threadsafe(coro, loop).result(timeout)


@pytest.fixture
def tab(tmp_path, loop):
    settings = test_settings(tmp_path, workers=1, warmup=False)
    service = StudyService(settings)
    on(loop, service.start())
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    played: list[tuple[Scenario, str]] = []
    t = studies_tab.build(
        server.gui, server.gui.add_tab_group(), service, loop, lambda sc, label: played.append((sc, label))
    )
    t.played = played  # type: ignore[attr-defined]
    yield t
    t.close()
    on(loop, service.stop())
    server.stop()


def test_the_tab_runs_a_two_axis_study_maps_it_and_replays_a_sample(tab, loop):
    tab.duration.value = 3.0
    (p1, k1, r1, n1), (p2, k2, r2, n2) = tab.axis_in
    p1.value, k1.value, r1.value, n1.value = "disturbance.speed", GRID, (0.0, 0.2), 2
    p2.value, k2.value, r2.value, n2.value = "vehicle.mass_scale.0", GRID, (0.8, 1.2), 2
    on(loop, tab._run_study())
    assert tab.study is not None and tab.study.n_samples == 4
    assert "Cannot" not in tab.study_md.content
    wait_for(lambda: "**Done**" in tab.study_md.content, 120, 0.05, "the study to finish")
    assert "held in" in tab.study_md.content and "of 4 samples" in tab.study_md.content
    assert tab.progress.value == 100.0
    assert len(tab.samples) == 4
    assert tab.map_img.visible and not tab.scatter.visible
    assert "disturbance.speed" in tab.map_md.content and "bottom to top" in tab.map_md.content
    # replay sample 3: the scenario of that sample goes to the play callback
    assert not tab.replay_btn.disabled
    on(loop, tab._replay(3))
    [(sc, label)] = tab.played
    assert sc.disturbance.speed == 0.2 and sc.vehicle.mass_scale[0] == 1.2 and sc.duration == 3.0
    assert "sample 3" in label
    # issue 22 item 13: a cell of the map picked from the list under it replays its sample
    # (the map of all four is drawn after Done is said, off the loop)
    lines = wait_for(lambda: len(tab.cell_pick.options) == 5 and tab.cell_pick.options, 30, 0.05, "4 cells")
    assert lines[0] == NO_CELL
    assert tab.cell_pick.value == NO_CELL and tab.replay_k.value == 0  # the list's own writes pick nothing
    top_left = next(o for o in lines if o.startswith("disturbance.speed = 0, vehicle.mass_scale.0 = 1.2: "))
    assert top_left.endswith("(sample 1)")
    tab.cell_pick.value = top_left
    assert tab.replay_k.value == 1
    on(loop, tab._replay(int(tab.replay_k.value)))
    sc, label = tab.played[-1]
    assert sc.disturbance.speed == 0.0 and sc.vehicle.mass_scale[0] == 1.2 and "sample 1" in label
    # redrawn (another KPI): the cell stays picked under its new line
    tab.colour_by.value = "min_funnel_margin"
    wait_for(lambda: tab.cell_pick.value != top_left, 30, 0.05, "the list redrawn")
    assert tab.cell_pick.value.startswith("disturbance.speed = 0, vehicle.mass_scale.0 = 1.2: ")
    assert tab.replay_k.value == 1


def test_a_one_axis_monte_carlo_study_is_a_scatter_of_the_chosen_kpi(tab, loop):
    tab.duration.value = 3.0
    (p1, k1, r1, _), (p2, *_rest) = tab.axis_in
    p1.value, k1.value, r1.value = "disturbance.speed", UNIFORM, (0.0, 0.3)
    p2.value = NO_AXIS
    tab.draws.value = 3
    tab.colour_by.value = "iae_norm"
    on(loop, tab._run_study())
    wait_for(lambda: "**Done**" in tab.study_md.content, 120, 0.05, "the study to finish")
    assert tab.scatter.visible and not tab.map_img.visible
    x, held_y, other_y = tab.scatter.data
    assert len(x) == 3 and np.all(np.diff(x) >= 0) and np.all((0.0 <= x) & (x <= 0.3))
    # every sample in one of the two series, with its iae_norm
    assert np.all(np.isfinite(held_y) ^ np.isfinite(other_y))
    assert "iae_norm" in tab.scatter.title


def test_a_bad_range_is_refused_in_words_before_anything_runs(tab, loop):
    (p1, k1, r1, _), _ = tab.axis_in
    p1.value, k1.value, r1.value = "disturbance.speed", GRID, (-1.0, 0.2)
    on(loop, tab._run_study())
    assert tab.study_md.content.startswith("**Cannot run:**")
    assert "disturbance.speed" in tab.study_md.content
    assert not tab.studies.running()  # nothing started


def test_the_tab_tunes_a_gain_draws_the_curve_and_runs_the_best(tab, loop):
    tab.duration.value = 3.0
    tab.tune_gain.value = "controller.gains.K2"
    tab.tune_range.value = (20.0, 200.0)
    tab.tune_trials.value = 3
    on(loop, tab._run_tune())
    wait_for(lambda: not tab.best_btn.disabled, 120, 0.05, "the tune's best")
    assert "Finished" in tab.tune_md.content and "controller.gains.K2 =" in tab.tune_md.content
    t, objective, best = tab.curve.data
    assert list(t) == [0.0, 1.0, 2.0]
    finite = best[np.isfinite(best)]
    assert np.all(np.diff(finite) <= 0)  # the best so far never rises
    on(loop, tab._play_best())
    [(sc, label)] = tab.played
    assert 20.0 <= sc.controller.gains.K2 <= 200.0 and "tuned" in label
