"""Performance indices (metrics.py) on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_core.metrics import compute_metrics, settling_time

T = np.linspace(0.0, 10.0, 1001)  # dt = 0.01 s
GRID = 1e-12  # linspace grid points differ from k/100 by rounding (~1e-15); a sample is 1e-2


def test_settling_time_of_a_decay():
    e = 2.0 * np.exp(-T)
    # |e| <= 0.1 from t = ln 20 = 2.9957 s on; the first grid point there is 3.00 s
    assert settling_time(T, e, 0.1) == pytest.approx(3.00, abs=GRID)


def test_settling_time_counts_the_last_excursion():
    e = 0.05 * np.ones_like(T)
    e[(T > 4.0) & (T < 6.0)] = -0.5  # leaves the band on (4, 6)
    # last sample outside is t = 5.99; it stays inside from the next sample, 6.00 s
    assert settling_time(T, e, 0.1) == pytest.approx(6.00, abs=GRID)


def test_settling_time_boundary_is_inside():
    e = np.where(T < 1.0, 1.0, 0.1)  # exactly on the tolerance counts as settled
    assert settling_time(T, e, 0.1) == pytest.approx(1.00, abs=GRID)


def test_settling_time_none_when_not_settled_or_not_finite():
    assert settling_time(T, np.sin(T), 0.1) is None  # ends outside (sin 10 = -0.54)
    e = np.zeros_like(T)
    e[-1] = np.nan
    assert settling_time(T, e, 0.1) is None
    assert settling_time(T[:0], e[:0], 0.1) is None
    e = np.zeros_like(T)
    e[500] = np.nan  # a NaN in the middle counts as outside
    assert settling_time(T, e, 0.1) == T[501]
    assert settling_time(T, np.zeros_like(T), 0.1) == 0.0  # inside from the first sample


def _data(t, e_x, e_y=None, e_psi=None):
    z = np.zeros_like(t)
    return {
        "t": t,
        "e_x": e_x,
        "e_y": z if e_y is None else e_y,
        "e_psi": z if e_psi is None else e_psi,
        "ebar_x": z + 1.0,
        "elow_x": z + 1.0,
        "ebar_y": z + 2.0,
        "elow_y": z + 2.0,
        "ebar_psi": z + 0.5,
        "elow_psi": z + 0.5,
        "tau_u": 3.0 * np.cos(t),
        "tau_r": z + 2.0,
    }


def test_integral_indices_by_trapezoid_on_known_functions():
    t = np.linspace(0.0, math.pi, 2001)
    h = t[1] - t[0]
    m = compute_metrics(_data(t, np.sin(t)), duration=math.pi)
    # trapezoid error bound: (b - a) h^2 max|f''| / 12, with max|f''| <= 2 + pi here
    bound = math.pi * h * h * (2.0 + math.pi) / 12.0
    assert m["iae_norm"] == pytest.approx(2.0, abs=bound)  # int_0^pi |sin t| dt
    assert m["ise_e_x"] == pytest.approx(math.pi / 2, abs=bound)  # int sin^2
    assert m["itae_e_x"] == pytest.approx(math.pi, abs=bound)  # int t sin t
    assert m["ise_e_y"] == 0.0 and m["itae_e_psi"] == 0.0
    assert m["int_tau_u_sq"] == pytest.approx(9.0 * math.pi / 2, abs=9 * bound)  # 9 int cos^2
    # a constant integrates exactly; the sum of 2000 panels rounds to ~1e-13 relative
    assert m["int_tau_r_sq"] == pytest.approx(4.0 * math.pi, rel=1e-12)
    assert m["max_abs_tau_u"] == 3.0
    assert m["final_e_x"] == np.sin(math.pi)  # the last sample, as recorded


def test_norm_integral_combines_the_axes():
    t = np.linspace(0.0, 1.0, 11)
    m = compute_metrics(_data(t, 0.3 + 0 * t, 0.4 + 0 * t, 0.0 * t), duration=1.0)
    # ||(0.3, 0.4, 0)|| = 0.5 over 1 s; sqrt and 10 panels round to a few ulps
    assert m["iae_norm"] == pytest.approx(0.5, rel=1e-14)


def test_funnel_margin_and_completeness():
    t = np.linspace(0.0, 2.0, 201)
    m = compute_metrics(_data(t, 0.0 * t), duration=2.0)
    assert m["min_funnel_margin"] == 0.5  # centred in every funnel (exact in binary)
    e_x = 0.5 + 0.0 * t  # funnel (-1, 1): margin (1 - 0.5) / 2 = 0.25
    assert compute_metrics(_data(t, e_x), 2.0)["min_funnel_margin"] == 0.25
    # a run that stopped early has no settling times (they need the whole run)
    short = compute_metrics(_data(t, 0.0 * t), duration=5.0)
    assert short["settling_e_x"] is None and short["t_recorded"] == 2.0
    assert compute_metrics(_data(t, 0.0 * t), 2.0)["settling_e_x"] == 0.0


def test_nan_rows_after_a_divergence_are_ignored():
    t = np.linspace(0.0, 2.0, 201)
    e = np.exp(-t)
    e[101:] = np.nan  # not recorded (the run stopped at t = 1 s)
    d = _data(t, e)
    m = compute_metrics(d, duration=2.0)
    assert m["t_recorded"] == 1.0
    # int_0^1 e^-t dt; trapezoid error <= (b - a) h^2 max|f''| / 12 = 8.3e-6 at h = 0.01
    assert m["iae_norm"] == pytest.approx(1.0 - math.exp(-1.0), abs=8.4e-6)
