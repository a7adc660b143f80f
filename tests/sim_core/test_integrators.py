"""The compiled integrators (integrators.advance) on linear test problems with closed forms.

The model is sim_core.linear: y' = A y with A stored in p (``p = [n, t_event, A row-major]``);
it writes ``aux = [t, y_0]`` so the record grid's aux rows can be checked, and its check stops
the run (code EV_LINEAR_T) once t >= t_event > 0. The arrays are set up as
sim_core.simulate.Simulation does (ist, fst, f0, aux, hist, rec_t, rec_y, rec_aux).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_core import integrators as I
from sim_core.linear import EV_LINEAR_T
from sim_core.models import MODEL_LINEAR

RK4, DOPRI, ROS, AUTO, BDF = I.METHOD_RK4, I.METHOD_DOPRI, I.METHOD_ROS, I.METHOD_AUTO, I.METHOD_BDF


HARMONIC = np.array([[0.0, 1.0], [-1.0, 0.0]])  # y = (cos t, -sin t) from (1, 0)


def harmonic_exact(t):
    t = np.asarray(t, dtype=float)
    return np.stack([np.cos(t), -np.sin(t)], axis=-1)


# stiff: eigenvalues -1 and -1e6, coupled by a rotation of the eigenbasis
STIFF_LAMBDA = np.array([-1.0, -1e6])
STIFF_V = np.array([[1.0, 1.0], [1.0, -1.0]]) / math.sqrt(2.0)
STIFF = STIFF_V @ np.diag(STIFF_LAMBDA) @ np.linalg.inv(STIFF_V)


def stiff_exact(t, y0):
    c = np.linalg.solve(STIFF_V, y0)
    return STIFF_V @ (np.exp(STIFF_LAMBDA * t) * c)


class Run:
    """One integration with Simulation's calling convention, possibly in several chunks."""

    def __init__(
        self,
        A,
        y0,
        method,
        *,
        rtol=1e-6,
        atol=1e-9,
        h0=1e-3,
        h_min=1e-14,
        h_max=1.0,
        rec_t=(),
        t_event=-1.0,
        jac_every=20,
    ):
        A = np.asarray(A, dtype=float)
        self.p = np.concatenate([[A.shape[0], t_event], A.ravel()])
        self.tab = np.zeros(1)
        self.y = np.array(y0, dtype=float)
        n = len(self.y)
        self.method = method
        self.opts = (rtol, atol, h0, h_min, h_max)
        self.jac_every = jac_every
        self.rec_t = np.asarray(rec_t, dtype=float)
        self.rec_y = np.full((len(self.rec_t), n), np.nan)
        self.rec_aux = np.full((len(self.rec_t), 2), np.nan)
        self.ist, self.fst, self.f0, self.aux, self.hist = I.start_arrays(method, h0, n, 2)
        self.t = 0.0

    def advance(self, t_end, max_steps=50_000_000):
        rtol, atol, h0, h_min, h_max = self.opts
        cfg = I.IntegratorConfig(
            method=self.method,
            rtol=rtol,
            atol=atol,
            h0=h0,
            h_min=h_min,
            h_max=h_max,
            stiff_start=0.5,
            stiff_span=0.05,
            h_stiff=1e-8,
            jac_every=self.jac_every,
            max_steps=max_steps,
        )
        status, self.t = I.advance(
            I.Problem(MODEL_LINEAR, self.p, self.tab),
            self.t,
            t_end,
            self.y,
            cfg,
            I.RunState(self.ist, self.fst, self.f0, self.aux, self.hist),
            I.RecordGrid(self.rec_t, self.rec_y, self.rec_aux),
        )
        return status

    @property
    def steps(self):
        return int(self.ist[I.I_STEPS])


# --- RK4: order 4 -------------------------------------------------------------------------


def test_rk4_is_fourth_order():
    T = 10.0
    hs, errs = [], []
    for n in (50, 100, 200, 400, 800):
        run = Run(HARMONIC, [1.0, 0.0], RK4, h0=T / n)
        assert run.advance(T) == I.ST_OK
        assert run.steps == n
        hs.append(T / n)
        errs.append(np.abs(run.y - harmonic_exact(T)).max())
    # errors from 1e-4 down to 2e-9, far above rounding (~1e-15 per step): a clean fit
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 3.7 <= order <= 4.3, f"observed order {order:.3f}"


# --- adaptive methods: tolerance proportionality ------------------------------------------


@pytest.mark.parametrize("method", [DOPRI, ROS, BDF])
def test_adaptive_error_decreases_with_rtol_and_meets_it(method):
    """Harmonic oscillator over 10 s (1.6 periods) at rtol 1e-3 .. 1e-9, atol = rtol / 1000.

    Both methods control the local error per step (max-norm-free RMS, scaled by
    atol + rtol |y| <= 1.001 rtol here), so the global error is at most the sum of the
    accepted local errors: <= steps x rtol (errors of an oscillator do not decay). Dormand-
    Prince advances with the 5th-order solution and in practice stays near 1-2 x rtol;
    Rosenbrock 2(3) advances with its 2nd-order solution, so its global error scales like
    rtol^(2/3) and reaches ~1e3 x rtol at tight tolerances, still within steps x rtol. BDF
    estimates the error of the order it steps with (variable, 1-5), so it scales like
    rtol^(k/(k+1)), between the two.
    """
    T = 10.0
    rtols = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]
    errs, steps = [], []
    for rtol in rtols:
        run = Run(HARMONIC, [1.0, 0.0], method, rtol=rtol, atol=rtol * 1e-3)
        assert run.advance(T) == I.ST_OK
        errs.append(np.abs(run.y - harmonic_exact(T)).max())
        steps.append(run.steps)
        assert errs[-1] <= run.steps * rtol * 1.001
    # a decade tighter is at least 2x more accurate (slowest expected: rtol^(2/3) = 4.6x)
    for e_loose, e_tight in zip(errs, errs[1:]):
        assert e_tight < 0.5 * e_loose
    assert steps == sorted(steps)
    if method == DOPRI:
        # the 5th-order solution with a 4th-order error estimate: within 5 x rtol
        assert all(e <= 5 * r for e, r in zip(errs, rtols))


# --- stiffness ---------------------------------------------------------------------------


def test_rosenbrock_handles_a_stiff_problem_in_few_steps():
    y0 = np.array([1.0, 0.0])
    ros = Run(STIFF, y0, ROS, rtol=1e-6, atol=1e-9, h0=1e-6)
    assert ros.advance(1.0) == I.ST_OK
    dopri = Run(STIFF, y0, DOPRI, rtol=1e-6, atol=1e-9, h0=1e-6)
    assert dopri.advance(1.0) == I.ST_OK
    exact = stiff_exact(1.0, y0)
    # both accurate to the per-step bound (steps x rtol, see above)
    assert np.abs(ros.y - exact).max() <= ros.steps * 1e-6
    assert np.abs(dopri.y - exact).max() <= dopri.steps * 1e-6
    # L-stable Rosenbrock: its step follows the slow mode (~180 steps measured)
    assert ros.steps < 500
    # explicit: stability needs h |lambda| <= 3.3 with |lambda| = 1e6, i.e. >= 3e5 steps/s
    assert dopri.steps > 1e5
    assert dopri.steps > 100 * ros.steps


def test_bdf_handles_a_stiff_problem_in_few_steps():
    y0 = np.array([1.0, 0.0])
    bdf = Run(STIFF, y0, BDF, rtol=1e-6, atol=1e-9, h0=1e-6)
    assert bdf.advance(1.0) == I.ST_OK
    assert np.abs(bdf.y - stiff_exact(1.0, y0)).max() <= bdf.steps * 1e-6
    # stable for any h on the fast mode (orders 1-2 are A-stable, 3-5 stable on the real
    # axis): the step follows the slow mode, as Rosenbrock's does; ~100 steps measured
    assert bdf.steps < 500
    # the linear model has an exact Jacobian, so Newton converges and J is reused: far fewer
    # Jacobians than steps
    assert int(bdf.ist[I.I_JAC]) < bdf.steps / 5
    # and it raises its order on the smooth tail
    assert int(bdf.ist[I.I_ORDER]) >= 3


def test_auto_hands_a_stiff_problem_to_bdf_by_measured_work():
    """Rosenbrock over [0, 0.5] s (stiff_start), then Dormand-Prince, whose stiffness test
    fires at once on the -1e6 mode; BDF's measured work per simulated second is lower, so
    auto hands over. It returns to Dormand-Prince after each implicit span to measure again,
    and the span doubles each time BDF wins again: 0.05, 0.1, 0.2, ... s, so over 2.5 s a
    handful of round trips, not the 50 that a fixed 0.05 s span would make."""
    # STIFF's slow eigenvector (1, 1) is exact in floating point, so once the fast mode has
    # decayed nothing excites it and Dormand-Prince sees a smooth problem; rotated by an
    # angle whose eigenvectors are not exact, rounding keeps exciting it, as in a real model
    a = 0.3
    v = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    stiff = v @ np.diag(STIFF_LAMBDA) @ v.T
    y0 = np.array([1.0, 0.0])
    auto = Run(stiff, y0, AUTO, rtol=1e-6, atol=1e-9, h0=1e-6)
    assert auto.advance(3.0) == I.ST_OK
    dopri = Run(stiff, y0, DOPRI, rtol=1e-6, atol=1e-9, h0=1e-6)
    assert dopri.advance(3.0) == I.ST_OK
    assert int(auto.ist[I.I_LU]) > 0 and int(auto.ist[I.I_AJAC]) > 0  # the implicit methods ran
    assert 3 <= int(auto.ist[I.I_SWITCHES]) <= 20
    assert auto.steps < dopri.steps / 100
    exact = v @ (np.exp(STIFF_LAMBDA * 3.0) * (v.T @ y0))
    assert np.abs(auto.y - exact).max() <= auto.steps * 1e-6


@settings(max_examples=60, deadline=None)
@given(
    order=st.integers(1, I.BDF_MAX_ORDER),
    factor=st.floats(0.1, 10.0),
    coeffs=st.lists(st.floats(-10.0, 10.0), min_size=I.BDF_MAX_ORDER + 1, max_size=I.BDF_MAX_ORDER + 1),
)
def test_bdf_history_rescaling_is_exact_on_polynomials(order, factor, coeffs):
    """D_j = nabla^j y at spacing h; rescaled by factor they must be the differences of the
    same polynomial (degree <= order) at spacing factor h: an identity, so to rounding."""
    poly = np.polynomial.Polynomial(coeffs[: order + 1])
    t1, h = 0.3, 0.05

    def differences(step):
        values = poly(t1 - step * np.arange(order + 1))  # y_n, y_{n-1}, ...
        d = np.zeros((I.N_HIST, 1))
        for j in range(order + 1):
            d[j, 0] = values[0]
            values = values[:-1] - values[1:]  # nabla
        return d

    hist = differences(h)
    scratch = [np.empty((I.N_HIST, I.N_HIST)) for _ in range(3)]
    I._rescale_history(hist, order, factor, *scratch)
    expected = differences(factor * h)
    scale = np.abs(poly.coef).sum() * max(1.0, factor) ** order
    np.testing.assert_allclose(hist[: order + 1], expected[: order + 1], rtol=0, atol=1e-11 * scale)


# --- record grid ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", [RK4, DOPRI, ROS, BDF])
def test_record_grid_interpolation_matches_closed_form(method):
    T, h_max = 4.0, 0.02
    rec_t = np.linspace(0.0, T, 301)[1:]  # not aligned with the steps
    rtol = 1e-10
    run = Run(HARMONIC, [1.0, 0.0], method, rtol=rtol, atol=1e-13, h0=0.0125, h_max=h_max, rec_t=rec_t)
    assert run.advance(T) == I.ST_OK
    assert int(run.ist[I.I_REC]) == len(rec_t)
    # integration error <= steps x rtol (see above) for the adaptive methods, and
    # C h^4 T ~ 1e-9 for RK4 at h = 0.0125; cubic Hermite interpolation between accepted
    # steps adds <= h^4 max|y''''| / 384 (= h_max^4 / 384 here) plus the endpoint errors
    integ = run.steps * rtol if method != RK4 else 1e-8
    tol = 2 * integ + h_max**4 / 384
    assert np.abs(run.rec_y - harmonic_exact(rec_t)).max() <= tol
    # the aux rows are the model's outputs at the recorded state and time
    assert np.array_equal(run.rec_aux[:, 0], rec_t)
    assert np.array_equal(run.rec_aux[:, 1], run.rec_y[:, 0])


def test_record_rows_beyond_the_end_are_left_untouched():
    rec_t = np.array([0.5, 1.0, 1.5])
    run = Run(HARMONIC, [1.0, 0.0], DOPRI, rec_t=rec_t)
    assert run.advance(1.0) == I.ST_OK
    assert int(run.ist[I.I_REC]) == 2
    assert np.all(np.isfinite(run.rec_y[:2])) and np.all(np.isnan(run.rec_y[2]))


# --- chunks ------------------------------------------------------------------------------


def test_rk4_in_chunks_is_bitwise_identical_when_chunks_fall_on_steps():
    """With a dyadic step (1/64 s) the step times are exact, a chunk end is a step end, and
    the only state carried between chunks (y, f0) is the same: bit-for-bit equal."""
    rec_t = np.linspace(0.0, 4.0, 41)[1:]
    one = Run(HARMONIC, [1.0, 0.0], RK4, h0=1.0 / 64, rec_t=rec_t)
    assert one.advance(4.0) == I.ST_OK
    many = Run(HARMONIC, [1.0, 0.0], RK4, h0=1.0 / 64, rec_t=rec_t)
    for t_end in (0.5, 1.0, 2.25, 4.0):
        assert many.advance(t_end) == I.ST_OK
    assert np.array_equal(one.y, many.y)
    assert np.array_equal(one.rec_y, many.rec_y)
    assert one.steps == many.steps == 256


@pytest.mark.parametrize("method", [RK4, DOPRI, ROS, BDF, AUTO])
def test_chunked_run_agrees_with_one_call(method):
    """Not bitwise in general: a chunk end shortens one step (so the step sequence after it
    differs), RK4's step times accumulate rounding differently, and Rosenbrock recomputes
    its Jacobian at every chunk start. Both runs approximate the same solution, so they agree
    within the sum of their error bounds (steps x rtol each; ~1e-8 measured at rtol 1e-8)."""
    rtol = 1e-8
    rec_t = np.linspace(0.0, 4.0, 81)[1:]
    kw = dict(rtol=rtol, atol=1e-11, h0=0.01, h_max=0.05, rec_t=rec_t)
    one = Run(HARMONIC, [1.0, 0.0], method, **kw)
    assert one.advance(4.0) == I.ST_OK
    many = Run(HARMONIC, [1.0, 0.0], method, **kw)
    for t_end in (1.0, 2.0, 3.0, 4.0):
        assert many.advance(t_end) == I.ST_OK
        assert many.t == t_end  # each chunk ends exactly where it was asked to
    bound = (one.steps + many.steps) * rtol if method != RK4 else 1e-12  # RK4: rounding only
    assert np.abs(one.rec_y - many.rec_y).max() <= bound
    assert np.abs(one.y - many.y).max() <= bound


# --- statuses ----------------------------------------------------------------------------


def test_model_check_stops_the_run_with_its_code():
    run = Run(HARMONIC, [1.0, 0.0], DOPRI, t_event=1.234)
    assert run.advance(5.0) == I.ST_EVENT
    assert int(run.ist[I.I_EVENT]) == EV_LINEAR_T
    # the check runs after every accepted step: it stops at the first step end past 1.234
    assert 1.234 <= run.t < 1.234 + 1.0
    # rtol 1e-6: the per-step bound steps x rtol (see above)
    np.testing.assert_allclose(run.y, harmonic_exact(run.t), rtol=0, atol=run.steps * 1e-6)


def test_step_budget_is_a_status_not_a_hang():
    run = Run(STIFF, [1.0, 0.0], DOPRI, h0=1e-6)
    assert run.advance(1.0, max_steps=1000) == I.ST_MAX_STEPS
    assert run.steps == 1000 and 0.0 < run.t < 1.0
    # and the run can be continued from there
    assert run.advance(1.0) == I.ST_OK
