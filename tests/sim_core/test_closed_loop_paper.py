"""The paper's Case 1 closed loop against the independent check recorded in NOTES.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

from sim_core import Scenario, Simulation
from sim_core import layout as L
from sim_core.closed_loop import closed_loop
from sim_core.presets import load_preset


def _case1(duration, **changes):
    sc = load_preset("paper-case-1")
    # the preset holds exactly the printed values: the Scenario defaults (but its duration)
    assert sc.model_dump(exclude={"name", "description", "duration"}) == Scenario().model_dump(
        exclude={"name", "description", "duration"}
    )
    return sc.model_copy(update={"duration": duration, **changes})


def test_case1_error_at_15s_matches_notes():
    """NOTES: "LSODA and Radau (rtol 1e-8) both carry it and agree to ~4 digits at t = 15 s:
    e = (0.0080, -0.0288, 0.0007)"."""
    res = Simulation(_case1(15.0)).run()
    assert res.status == "finished", res.reason
    assert res.t_end == 15.0 and res.data["t"][-1] == 15.0
    e = [res.data[k][-1] for k in ("e_x", "e_y", "e_psi")]
    # NOTES prints 4 decimals (rounding: +-5e-5) of runs that agree to ~4 digits (another
    # ~5e-5): 1e-4 absolute
    np.testing.assert_allclose(e, [0.0080, -0.0288, 0.0007], rtol=0, atol=1e-4)


def test_initial_yaw_error_per_approach_option():
    """NOTES item 2: e_psi(0) = +0.785 with `toward`, -2.36 (outside the funnel) with `literal`."""
    sim = Simulation(_case1(1.0))
    assert sim.status == "running"
    # eta(0) = (-2, 2, 0), eta_d(0) = (0, 0): psi_alpha = atan2(-2, 2) = -pi/4 up to
    # 1 - tanh(8 / delta) = 2e-7 of the blend
    assert math.isclose(sim.rows()["e_psi"][0], math.pi / 4, abs_tol=1e-5)

    lit = _case1(1.0)
    lit = lit.model_copy(
        update={
            "controller": lit.controller.model_copy(
                update={"options": lit.controller.options.model_copy(update={"approach": "literal"})}
            )
        }
    )
    sim = Simulation(lit)
    e_psi0 = sim.rows()["e_psi"][0]
    # atan2(2, -2) = 3 pi / 4; e_psi = wrap(0 - 3 pi / 4) = -2.356 (same 2e-7 blend error)
    assert math.isclose(e_psi0, -3 * math.pi / 4, abs_tol=1e-5)
    # outside the prescribed yaw funnel (-0.5, 1.0): the run stops at once, with a sentence
    assert sim.status == "diverged"
    assert "e_psi" in sim.reason and "lower funnel bound" in sim.reason
    # and the Scenario refuses it before it runs, with the same numbers
    with pytest.raises(ValidationError, match=r"e_psi = -2.356 rad .* -0.5 < e_psi < 1 rad"):
        Scenario.model_validate(lit.model_dump())


def test_case1_with_printed_gains_diverges_on_the_sway_mismatch(case1_printed_gains_40s):
    """NOTES: every delta and T_d "fails at 24-36 s with |X_d2| -> 50" (K2 = 50)."""
    res = case1_printed_gains_40s  # the run of _case1(40.0), shared (conftest.py)
    assert res.status == "diverged"
    assert 20.0 < res.t_end < 40.0
    assert "K2" in res.reason and "X_d2" in res.reason
    assert "K2 = 50" in res.reason
    # it is a real event of the run, not a numerical failure: the state is finite up to it
    n = int(round(res.t_end * 100))  # record rate 100 Hz
    assert np.all(np.isfinite(res.data["e_y"][:n]))


@pytest.mark.parametrize(
    "rtol,rel,floor",
    [
        # the defaults (rtol 1e-6): the adaptive gains integrate the violent start (loop gain
        # ~1e9 1/s, NOTES), which amplifies local errors; measured worst 6e-5 relative (m33_hat,
        # theta_hat), and 1.7e-6 m on x (which passes near 0: |x| = 3e-4 m), where auto runs
        # BDF from 0.6 s on (its global error is a few times its per-step atol of 1e-8 times
        # the steps; Dormand-Prince's was 1.4e-7 m): one decade of margin on each
        (None, 1e-3, 2e-5),
        # tight (rtol 1e-9): measured worst 1e-6 relative; one decade of margin
        (1e-9, 1e-5, 1e-8),
    ],
)
def test_case1_first_two_seconds_agree_with_scipy_radau(rtol, rel, floor):
    T = 2.0
    sc = _case1(T, record_rate=10.0)
    if rtol is not None:
        sc = sc.model_copy(
            update={"integrator": sc.integrator.model_copy(update={"rtol": rtol, "atol": rtol * 1e-2})}
        )
    sim = Simulation(sc)
    y0 = sim.y.copy()
    res = sim.run()
    assert res.status == "finished", res.reason
    p, tab = sim.p, sim.tab
    aux = np.zeros(L.N_AUX)  # scratch

    def f(t, y):
        dy = np.empty(L.N_STATE)
        closed_loop(t, np.ascontiguousarray(y), p, tab, dy, aux)
        return dy

    ref = solve_ivp(f, (0.0, T), y0, method="Radau", rtol=1e-9, atol=1e-11)
    assert ref.success
    y_ref = ref.y[:, -1]
    err = np.abs(sim.y - y_ref)
    assert np.all(err <= rel * np.abs(y_ref) + floor), err / (np.abs(y_ref) + floor)
