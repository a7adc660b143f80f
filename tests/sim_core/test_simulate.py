"""Running scenarios (simulate.py): endings, live gain changes, saturation, determinism."""

from __future__ import annotations

import importlib
import math
from unittest.mock import ANY

import numpy as np
import pytest
from pydantic import ValidationError

from sim_core import COLUMNS, Scenario, Simulation, simulate
from sim_core import integrators as I
from sim_core import layout as L
from sim_core.closed_loop import EV_FUNNEL, EV_NONFINITE, EV_SWAY, closed_loop
from sim_core.outcome import EndCause
from sim_core.presets import load_preset, with_overrides


def _arrays(sim):
    return sim.rec_t, sim.rec_y, sim.rec_aux


# --- determinism (Gymnasium's contract: same scenario and seed, same bits) -----------------


@pytest.mark.parametrize(
    "scenario",
    [
        pytest.param(
            lambda: load_preset("paper-case-1").model_copy(update={"duration": 5.0}), id="paper-case-1-5s"
        ),
        pytest.param(
            lambda: Scenario(
                duration=5.0,
                disturbance={"kind": "gauss-markov", "seed": 11, "sigma": 0.2, "time_constant": 2.0},
            ),
            id="gauss-markov-5s",
        ),
    ],
)
def test_runs_are_bitwise_deterministic(scenario):
    a = Simulation(scenario())
    ra = a.run()
    b = Simulation(scenario())
    rb = b.run()
    assert ra.status == rb.status == "finished"
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x.tobytes() == y.tobytes()  # bit for bit (also tells -0.0 from 0.0)
    assert ra.stats["steps"] == rb.stats["steps"]
    assert all(np.isfinite(ra.data[c]).all() for c in COLUMNS)


def test_gauss_markov_seed_changes_the_run():
    def run(seed):
        return simulate(
            Scenario(
                duration=2.0,
                disturbance={"kind": "gauss-markov", "seed": seed, "sigma": 0.5, "time_constant": 1.0},
            )
        )

    a, b = run(1), run(2)
    assert a.status == b.status == "finished"
    assert not np.array_equal(a.data["x"], b.data["x"])


# --- endings: a status and a sentence, never a traceback --------------------------------


NARROW_X = {
    "duration": 2.0,
    "funnel": {"x": {"ebar0": 0.5, "ebar_inf": 0.1, "elow0": 0.5, "elow_inf": 0.1, "mu": 0.1}},
}


def test_a_start_outside_the_funnel_is_refused_by_the_scenario_naming_the_axis_and_both_numbers():
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(NARROW_X)  # e_x(0) = -2 m, funnel (-0.5, 0.5)
    (err,) = info.value.errors()
    assert err["loc"] == ("initial", "eta") and err["type"] == "start_outside_funnel"
    assert "e_x = -2 m" in err["msg"] and "-0.5 < e_x < 0.5 m" in err["msg"]


def test_error_outside_the_funnel_at_the_start_ends_diverged_naming_the_axis():
    # a run recorded before the Scenario refused such starts still ends at t = 0, by the
    # compiled check
    sc = Scenario.from_record(NARROW_X)
    res = simulate(sc)  # e_x(0) = -2 m, funnel (-0.5, 0.5)
    assert res.status == "diverged"
    assert res.t_end == 0.0
    assert res.reason.startswith("e_x is outside its lower funnel bound at the start")
    assert "-2 m" in res.reason and "-0.5 m" in res.reason
    assert res.end_cause is EndCause.FUNNEL_EXIT
    # decided by the initial check, before any step
    sim = Simulation(sc)
    assert sim.done and sim.end_cause is EndCause.FUNNEL_EXIT and sim.stats()["steps"] == 0


@pytest.mark.parametrize(
    "changes,phrase,cause",
    [
        # gains far beyond the printed ones: the closed loop's stiffness outruns h_min
        (
            {"controller": {"gains": {"K3": [1e6] * 5, "Gamma": 1e6, "H": [1e6] * 3}}},
            "step size fell to",
            EndCause.STEP_UNDERFLOW,
        ),
        # an explicit fixed step far too long for this loop: the state overflows to inf/NaN
        ({"integrator": {"method": "rk4", "h0": 0.01}}, "non-finite", EndCause.NON_FINITE),
    ],
)
def test_numerical_failure_ends_diverged_with_a_sentence(changes, phrase, cause):
    res = simulate(Scenario.model_validate({"duration": 2.0, **changes}))
    assert res.status == "diverged"
    assert isinstance(res.reason, str) and phrase in res.reason
    assert res.reason.endswith(".") and "Traceback" not in res.reason
    assert res.t_end < 2.0
    assert res.end_cause is cause and res.end_cause.diverged


# --- end causes: the machine-readable twin of the sentence ---------------------------------


def test_a_run_that_reaches_its_duration_ends_completed():
    sim = Simulation(with_overrides(load_preset("demo-sinusoid"), {"duration": 2.0}))
    assert sim.end_cause is None  # running
    sim.advance(1.0)
    assert sim.status == "running" and sim.end_cause is None
    assert sim.result().end_cause is None  # a result asked mid-run
    res = sim.run()
    assert res.status == "finished" and res.t_end == 2.0
    assert res.end_cause is sim.end_cause is EndCause.COMPLETED
    assert not res.end_cause.diverged


def test_paper_case_1_ends_on_the_sway_mismatch(case1_printed_gains_40s):
    res = case1_printed_gains_40s  # also read by test_closed_loop_paper.py
    assert res.status == "diverged" and "K2" in res.reason
    assert res.end_cause is EndCause.SWAY_MISMATCH and res.end_cause.diverged


def test_a_spent_step_budget_ends_step_budget(monkeypatch):
    # the module itself (sim_core.simulate the attribute is the function simulate)
    monkeypatch.setattr(importlib.import_module("sim_core.simulate"), "_STEP_BUDGET", 50)
    res = simulate(Scenario(duration=1.0))  # the stiff start needs thousands of steps
    assert res.status == "diverged" and "step budget" in res.reason
    assert res.stats["steps"] == 50
    assert res.end_cause is EndCause.STEP_BUDGET


def test_every_event_and_failure_status_has_its_end_cause():
    """Also the causes no cheap scenario reaches (a non-finite state after an accepted step:
    every method rejects non-finite stages first)."""
    sim = Simulation(Scenario(duration=1.0))
    for j in range(3):
        assert sim._event_cause(EV_FUNNEL + j) is EndCause.FUNNEL_EXIT
    assert sim._event_cause(EV_SWAY) is EndCause.SWAY_MISMATCH
    assert sim._event_cause(EV_NONFINITE) is EndCause.NON_FINITE
    assert sim._cause(I.ST_NONFINITE) is EndCause.NON_FINITE
    assert sim._cause(I.ST_UNDERFLOW) is EndCause.STEP_UNDERFLOW
    assert sim._cause(I.ST_MAX_STEPS) is EndCause.STEP_BUDGET
    sim.ist[I.I_EVENT] = EV_SWAY
    assert sim._cause(I.ST_EVENT) is EndCause.SWAY_MISMATCH


# --- live gain changes -----------------------------------------------------------------


def _two_chunks(change=None):
    sim = Simulation(Scenario(duration=2.0))
    sim.advance(1.0)
    if change:
        sim.set_gains(**change)
    sim.advance(1.0)
    assert sim.status == "finished", sim.reason
    return sim


def test_set_gains_changes_the_run_afterwards_and_not_before():
    change = {"K1": (0.5, 0.5, 8.0)}
    base = _two_chunks()
    live = _two_chunks(change)
    assert live.events == [{"t": 1.0, "type": "set_gains", "changes": change}]
    assert base.events == []
    assert live.gains.K1 == (0.5, 0.5, 8.0) and live.p[L.P_K1 + 2] == 8.0
    k = int(np.searchsorted(live.rec_t, 1.0, side="right"))  # rows with t <= 1 s
    # before (and at) the change: the same bits
    assert base.rec_y[:k].tobytes() == live.rec_y[:k].tobytes()
    assert base.rec_aux[:k].tobytes() == live.rec_aux[:k].tobytes()
    # after: a real change of the trajectory, far above integration noise (rtol 1e-6)
    dy = np.abs(base.rec_y[k:] - live.rec_y[k:]).max(axis=0)
    assert dy[L.Y] > 1e-4 and dy[L.PSI] > 1e-4


# set_gains must also drop the derivative carried between chunks (it had the old gains)
@pytest.mark.parametrize("change", [{"Gamma": 2000.0}, {"K1": (0.01, 0.01, 8.0)}])
def test_first_step_after_set_gains_uses_the_new_right_hand_side(change):
    h = 1e-6  # one RK4 step of the paper loop (RK4 itself only fails at ~5e-5 s, NOTES)
    sim = Simulation(Scenario(duration=1.0, integrator={"method": "rk4", "h0": h}))
    sim.advance(2 * h)
    t0, y0 = sim.t, sim.y.copy()
    sim.set_gains(**change)
    p, tab = sim.p, sim.tab

    def f(t, y):
        dy, aux = np.zeros(L.N_STATE), np.zeros(L.N_AUX)
        closed_loop(t, y, p, tab, dy, aux)
        return dy

    k1 = f(t0, y0)
    k2 = f(t0 + h / 2, y0 + h / 2 * k1)
    k3 = f(t0 + h / 2, y0 + h / 2 * k2)
    k4 = f(t0 + h, y0 + h * k3)
    expected = y0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    sim.advance(h)
    assert math.isclose(sim.t, t0 + h, rel_tol=1e-12)  # t0 + h rounds once
    # the same four stages in another order of summation: a few ulps per component
    np.testing.assert_allclose(sim.y, expected, rtol=1e-12, atol=1e-15)


def test_set_gains_out_of_range_raises_and_changes_nothing():
    sim = Simulation(Scenario(duration=2.0))
    sim.advance(0.5)
    before_gains, before_p = sim.gains, sim.p.copy()
    with pytest.raises(ValidationError) as info:
        sim.set_gains(K2=-1.0)
    assert any(err["loc"] == ("K2",) for err in info.value.errors())
    with pytest.raises(ValidationError):
        sim.set_gains(K1=(0.01, 0.0, 4.0))  # K1 must be positive definite (> 0)
    assert sim.gains == before_gains
    assert np.array_equal(sim.p, before_p)
    assert sim.events == []
    sim.advance(1.5)
    assert sim.status == "finished"


# --- actuators -------------------------------------------------------------------------


def test_actuator_limits_hold_in_the_record():
    res = simulate(Scenario(duration=2.0, actuators={"tau_u_max": 100.0, "tau_r_max": 50.0}))
    assert res.status == "finished", res.reason
    tau_u, tau_r = res.data["tau_u"], res.data["tau_r"]
    assert np.abs(tau_u).max() <= 100.0 and np.abs(tau_r).max() <= 50.0
    # and the limits are active (the unsaturated law asks for ~1e3-1e4 N at the start)
    assert np.abs(tau_u).max() == 100.0 and np.abs(tau_r).max() == 50.0
    free = simulate(Scenario(duration=0.1))
    assert np.abs(free.data["tau_r"]).max() > 50.0


# --- the record ----------------------------------------------------------------------


def test_record_grid_and_columns():
    sc = Scenario(duration=1.0, record_rate=50.0)
    res = simulate(sc)
    assert tuple(res.data) == COLUMNS
    assert len(res.data["t"]) == 51
    np.testing.assert_array_equal(res.data["t"], np.arange(51) / 50.0)
    # the recorded funnel is eqs. (7)-(8) of the scenario's funnel (same formula: ulps)
    t = res.data["t"]
    np.testing.assert_allclose(res.data["ebar_x"], 0.9 * np.exp(-0.1 * t) + 0.1, rtol=1e-14)
    np.testing.assert_allclose(res.data["elow_psi"], 0.46 * np.exp(-0.1 * t) + 0.04, rtol=1e-14)
    # e = eta - eta_alpha (4) in the recorded rows (one subtraction of ~2 m values: ulps)
    np.testing.assert_allclose(res.data["e_x"], res.data["x"] - res.data["x_d"], atol=1e-12)
    assert np.all(res.data["e_x"] < res.data["ebar_x"])
    assert np.all(res.data["e_x"] > -res.data["elow_x"])


def test_with_overrides_applies_a_valid_path():
    sc = with_overrides(
        load_preset("paper-case-1"), {"controller.gains.K2": "2000", "disturbance.kind": "current"}
    )
    assert sc.controller.gains.K2 == 2000.0
    assert sc.disturbance.kind == "current" and sc.disturbance.speed == 0.2  # its defaults
    assert Simulation(sc).p[L.P_K2] == 2000.0


def test_every_integrator_failure_status_is_explained():
    """Every status advance can return maps to a sentence (the step budget one included)."""
    sim = Simulation(Scenario(duration=1.0))
    for status in (I.ST_NONFINITE, I.ST_MAX_STEPS, I.ST_UNDERFLOW):
        text = sim._explain(status)
        assert text.endswith(".") and "t = " in text


def test_with_overrides_sets_a_tuple_element_by_its_index():
    sc = with_overrides(load_preset("demo-sinusoid"), {"vehicle.mass_scale.1": 1.3, "initial.eta.0": "-3"})
    assert sc.vehicle.mass_scale == (1.0, 1.3, 1.0)
    assert sc.initial.eta == (-3.0, 2.0, 0.0)
    with pytest.raises(ValueError, match=r"vehicle.mass_scale.3: no such field"):
        with_overrides(load_preset("demo-sinusoid"), {"vehicle.mass_scale.3": 1.0})
    with pytest.raises(ValidationError, match="mass_scale.0"):
        with_overrides(load_preset("demo-sinusoid"), {"vehicle.mass_scale.0": 2.5})


def test_with_overrides_sets_a_field_of_a_kind_switched_to_before():
    sc = with_overrides(
        load_preset("demo-sinusoid"), {"disturbance.kind": "gauss-markov", "disturbance.seed": 4}
    )
    assert sc.disturbance.kind == "gauss-markov" and sc.disturbance.seed == 4
    assert sc.disturbance.sigma == 0.05  # the rest: its defaults
    with pytest.raises(ValidationError, match="disturbance.gauss-markov.speed"):
        with_overrides(
            load_preset("demo-sinusoid"), {"disturbance.kind": "gauss-markov", "disturbance.speed": 1}
        )


# --- metrics of a run (compute_metrics reads a few columns, copied once) ----------------


def _metrics_from_every_column(data, duration):
    """The metrics as first written: every column masked to the finite rows, np.diff(t)
    for each integral. The fast path must give these numbers bit for bit."""
    ok = np.isfinite(data["e_x"])
    c = {k: v[ok] for k, v in data.items()}
    t = c["t"]

    def trapz(y):
        return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) >= 2 else 0.0

    m = {"iae_norm": trapz(np.sqrt(c["e_x"] ** 2 + c["e_y"] ** 2 + c["e_psi"] ** 2))}
    for a in ("e_x", "e_y", "e_psi"):
        m[f"ise_{a}"] = trapz(c[a] * c[a])
        m[f"itae_{a}"] = trapz(t * np.abs(c[a]))
        m[f"final_{a}"] = float(c[a][-1])
    for u in ("tau_u", "tau_r"):
        m[f"max_abs_{u}"] = float(np.abs(c[u]).max())
        m[f"max_abs_{u}_after_1s"] = float(np.abs(c[u])[t > 1.0].max())
        m[f"int_{u}_sq"] = trapz(c[u] ** 2)
    m["min_funnel_margin"] = float(
        np.min(
            [
                np.minimum(c[f"ebar_{a}"] - c[f"e_{a}"], c[f"e_{a}"] + c[f"elow_{a}"])
                / (c[f"ebar_{a}"] + c[f"elow_{a}"])
                for a in ("x", "y", "psi")
            ]
        )
    )
    return m


def test_metrics_of_runs_match_every_column_masked(case1_printed_gains_40s):
    from sim_core.metrics import compute_metrics

    finished = simulate(with_overrides(load_preset("demo-sinusoid"), {"duration": 20.0}))
    assert finished.status == "finished"
    diverged = case1_printed_gains_40s  # stopped at t = 24.259 s on the sway mismatch
    # rows after a non-finite state are NaN: the masked path (the last 300 rows here)
    holed = {k: v.copy() for k, v in finished.data.items()}
    for k in holed:
        if k != "t":
            holed[k][-300:] = np.nan
    for data in (finished.data, diverged.data, holed):
        want = _metrics_from_every_column(data, 0.0)
        got = compute_metrics(data, 20.0)
        assert {k: got[k] for k in want} == want  # ==: the same floats, not merely close ones
    assert compute_metrics(holed, 20.0)["settling_e_x"] is None  # it did not reach 20 s
    assert finished.metrics == {**compute_metrics(finished.data, 20.0), "max_abs_sway_mismatch": ANY}


def test_a_run_that_left_its_funnel_has_a_margin_at_or_below_zero():
    """A funnel_exit run stops between two record rows, at the state that reached the bound.
    Its min_funnel_margin came from the rows alone and was above 0 for every such sample of
    the robustness studies (this one: 0.237, with e_psi past its bound in the sentence). The
    margin now includes the state the run ended in."""
    # demo-sinusoid-mass-50's sample 31 (docs/robustness): e_psi leaves at t = 17.8 s
    sc = with_overrides(
        load_preset("demo-sinusoid"),
        {
            "vehicle.mass_scale.0": 1.4317773246073955,
            "vehicle.mass_scale.1": 0.6162367653943177,
            "vehicle.mass_scale.2": 1.1757675082167465,
        },
    )
    res = simulate(sc)
    assert res.end_cause == EndCause.FUNNEL_EXIT, res.reason
    margin = res.metrics["min_funnel_margin"]
    assert margin is not None and margin <= 0.0, (margin, res.reason)
    ok = np.isfinite(res.data["e_psi"])
    rows = {
        ax: np.minimum(res.data[hi][ok] - res.data[ax][ok], res.data[ax][ok] + res.data[lo][ok])
        / (res.data[hi][ok] + res.data[lo][ok])
        for ax, hi, lo in (
            ("e_x", "ebar_x", "elow_x"),
            ("e_y", "ebar_y", "elow_y"),
            ("e_psi", "ebar_psi", "elow_psi"),
        )
    }
    assert min(r.min() for r in rows.values()) > 0.0  # the rows alone never show the exit


def test_a_completed_run_s_margin_is_its_rows_own():
    """Only a run that stopped early gains its end state: a completed run ends on a record
    row, and its margin is the rows' (metrics.compute_metrics) to the last bit."""
    from sim_core.metrics import compute_metrics

    res = simulate(with_overrides(load_preset("demo-sinusoid"), {"duration": 20}))
    assert res.end_cause == EndCause.COMPLETED
    assert res.metrics["min_funnel_margin"] == compute_metrics(res.data, 20)["min_funnel_margin"]
