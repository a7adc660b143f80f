"""Compiled ODE integrators over the models of :mod:`sim_core.models`.

The integrator knows nothing of vehicles or controllers: it calls the model
``f(t, y, p, tab, dy, aux)``, its stop test and its Jacobian by model code through
:mod:`sim_core.models`, so that every function here is cached on disk. It advances
the state from ``t`` to ``t_end`` (one chunk), writes states on a fixed record grid by cubic
Hermite interpolation between accepted steps (so the output does not depend on the internal
steps), and calls the model's ``check(t, y, aux, p) -> int`` after every accepted step so the
model can stop the run (funnel exit, ...). Everything it carries between chunks lives in a
:class:`RunState` (the ``ist`` (int64) and ``fst`` (float64) slot arrays, f and the model's
outputs at the current point, the BDF history), so a run can be paused, re-parameterised
(new gains in ``p``) and continued.

Methods
-------
``METHOD_RK4``   classical 4th-order Runge-Kutta, fixed step ``h0``.
``METHOD_DOPRI`` Dormand-Prince 5(4), adaptive, with Hairer's stiffness detection.
``METHOD_ROS``   the L-stable Rosenbrock 2(3) pair of Shampine & Reichelt (MATLAB's ode23s),
                 adaptive, a finite-difference Jacobian every ``jac_every`` accepted steps
                 (and after a rejected step that used an older one).
``METHOD_BDF``   the variable-order (1-5) numerical differentiation formulas of
                 Klopfenstein and Shampine (the NDF of MATLAB's ode15s) in the
                 quasi-constant step form: backward differences of y carried in ``hist``,
                 a simplified Newton iteration on ``I - h/alpha_k J`` with the model's
                 Jacobian (finite differences where it has none), refreshed only when
                 Newton fails to converge, and order and step chosen after ``k + 1``
                 steps of equal size.
``METHOD_AUTO``  whichever method costs less, decided by work counts (never by wall time,
                 so runs stay deterministic): Rosenbrock over the violent start
                 ``[0, stiff_start]`` (the most accurate there: BDF's error in the
                 adaptive gains after it is ten times larger at the same tolerance), then
                 Dormand-Prince or BDF. When Dormand-Prince
                 detects stiffness (h |lambda| > ``STIFF_H_LAMBDA`` on ``STIFF_STEPS``
                 accepted steps) it compares its own work per simulated second with the
                 implicit method's last measured figure and hands over only if that was
                 cheaper (or has not been measured for ``COST_AGE`` seconds: the stiffness
                 of this loop grows as the funnel shrinks), for at least the implicit
                 span (``stiff_span``, doubled each time the implicit method wins again,
                 up to ``IMPL_SPAN_MAX``); otherwise it stays explicit for ``RETRY_SPAN``
                 seconds before asking again. A Dormand-Prince step under ``h_stiff``
                 always hands over (explicit stability has failed).

Configuration
-------------
How to integrate (method, tolerances, step limits, the auto method's spans, the step
budget) is one immutable record, :class:`IntegratorConfig`, a NamedTuple: numba passes it
as a struct, so reading its fields costs what reading scalar arguments did, and a function
taking it can be cached on disk (its type is part of the signature, keyed by the class).
``sim_core.compiled.integrator_config`` builds it from a Scenario. The other arguments of
:func:`advance` are records of the same kind: :class:`Problem` (what to integrate: the
model code, ``p``, ``tab``), :class:`RunState` (what the run carries) and
:class:`RecordGrid` (where it records), so a call is
``advance(problem, t, t_end, y, cfg, run, record)``.

Structure
---------
One stepper per method takes that method's steps from (t, y) until the call ends, the run
ends or the auto method hands over: :func:`_rk4_steps`, :func:`_dopri_steps`,
:func:`_ros_steps`, :func:`_bdf_steps`. A step is the first try (:func:`_first_try`: the
last step of a chunk ends on ``t_end``), attempts shrinking down to ``h_min`` while they are
rejected, the record grid (:func:`_step_to` for the one-step methods, :func:`_record_bdf`),
the auto method's hand-over policy (:func:`_span_over` on the implicit methods,
:func:`_dopri_hands_over` on Dormand-Prince) and the model's stop test
(:func:`_span_status`). :func:`advance` is the dispatcher: it runs the stepper of the
current method and, after a hand-over, the one handed to (a Dormand-Prince step rejected
below ``h_stiff`` is retried by BDF), and keeps the next call's first step in ``fst[F_H]``.
What one call works on is a :class:`Chunk`; its scratch, and the Jacobian the implicit
methods share within it, a :class:`Workspace`.

A stepper owns its loop, rather than being called for each step, because of what a call
costs in numba: every array a compiled function is given (every array of a NamedTuple, too)
has its reference count raised and dropped per call, two atomic operations each, and
llvmlite's refprune pass removes such pairs only from simple functions. Steppers called per
attempt with the two dozen arrays they use took 12 to 28 more increments per step than the
one function they replaced, and about 10 % more CPU time on paper-case-1-k2000. A stepper
takes its arrays out of the Chunk once per span, and its steps call what that function
called, with the same arrays (tests/sim_core/test_integrator_refcounts.py counts the
increments per step).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from sim_core._jit import jit
from sim_core._types import FloatArray, IntArray
from sim_core.models import jacobian, rhs, stop

METHOD_RK4, METHOD_DOPRI, METHOD_ROS, METHOD_AUTO, METHOD_BDF = 0, 1, 2, 3, 4

# status codes returned by `advance`
ST_OK = 0  # reached t_end
ST_UNDERFLOW = 1  # step size fell below h_min
ST_NONFINITE = 2  # the state or its derivative is not finite
ST_EVENT = 3  # the model's check stopped the run; its code is in ist[I_EVENT]
ST_MAX_STEPS = 4  # the chunk's step budget ran out

# ist slots
(
    I_STEPS,
    I_REJECTED,
    I_RHS,
    I_JAC,
    I_EVENT,
    I_SUB,
    I_STIFF,
    I_NONSTIFF,
    I_REC,
    I_SWITCHES,
    I_JAC_AGE,
    I_LU,
    I_ORDER,  # BDF: the order of the carried history
    I_EQUAL,  # BDF: steps taken since the step size last changed
    I_HIST_OK,  # BDF: 1 while ``hist`` holds the differences at the current (t, y)
    I_AJAC,  # analytic Jacobians evaluated (finite-difference ones count in I_RHS)
) = range(16)
N_IST = 16
# fst slots
(
    F_H,
    F_T_SWITCH,
    F_HAVE_F0,
    F_WORK_SWITCH,
    F_COST_IMPL,  # auto: the implicit method's last measured work per simulated second
    F_COST_DOPRI,
    F_RETRY_T,
    F_T_COST_IMPL,
    F_IMPL_SPAN,  # auto: least time on the implicit method after a hand-over, s
    F_H_HIST,  # BDF: the step the differences in ``hist`` are spaced by
    F_CRATE,  # BDF: the Newton iteration's last convergence rate
) = range(11)
N_FST = 11


class IntegratorConfig(NamedTuple):
    """How :func:`advance` integrates; immutable, and one argument instead of eleven.

    The field types are part of the compiled signature: give ints and floats as annotated
    (numba compiles another specialisation for, say, an int ``rtol``).
    """

    method: int  # METHOD_RK4 | METHOD_DOPRI | METHOD_ROS | METHOD_AUTO | METHOD_BDF
    rtol: float  # relative tolerance of the adaptive methods
    atol: float  # absolute tolerance, in each state's own unit
    h0: float  # s, first step (the fixed step of RK4)
    h_min: float  # s, a step that must shrink below this ends the call with ST_UNDERFLOW
    h_max: float  # s, largest step
    stiff_start: float  # s, auto: Rosenbrock over [0, stiff_start]
    stiff_span: float  # s, auto: least time on BDF after a later hand-over (it grows)
    h_stiff: float  # s, auto: a Dormand-Prince step below this hands over to BDF
    jac_every: int  # accepted steps between Jacobians (Rosenbrock; BDF: at most this many)
    max_steps: int  # accepted steps one call may take before it returns ST_MAX_STEPS


class Problem(NamedTuple):
    """What :func:`advance` integrates: a model of :mod:`sim_core.models` and its data."""

    model: int  # a MODEL_* code of sim_core.models
    p: FloatArray  # the model's parameters (rewritten between calls by a gain change)
    tab: FloatArray  # the model's tables (sim_core.layout)


class RunState(NamedTuple):
    """What a run carries from one :func:`advance` call to the next (see "Methods")."""

    ist: IntArray  # the I_* slots: counters, the auto method's choice, the BDF's order
    fst: FloatArray  # the F_* slots: the step size, the auto method's work figures
    f0: FloatArray  # f(t, y), valid while fst[F_HAVE_F0] is set
    aux: FloatArray  # the model's outputs at (t, y)
    hist: FloatArray  # N_HIST x n: the BDF's backward differences D_0 .. D_{k+2}


class RecordGrid(NamedTuple):
    """Where :func:`advance` writes the states on the record grid, from row ``ist[I_REC]`` on."""

    t: FloatArray  # s, the record times, increasing
    y: FloatArray  # rows x n: the state at each record time
    aux: FloatArray  # rows x n_aux: the model's outputs there


def start_arrays(method: int, h0: float, n: int, n_aux: int) -> RunState:
    """The (ist, fst, f0, aux, hist) of a run that has not started: nothing measured yet,
    the first step ``h0``, and ``auto`` on Rosenbrock for its start. f0 and aux are zero and
    ``fst[F_HAVE_F0]`` clear: :func:`advance` evaluates f(t, y) first unless the caller sets
    them and the flag."""
    ist = np.zeros(N_IST, dtype=np.int64)
    fst = np.zeros(N_FST)
    ist[I_SUB] = METHOD_ROS if method == METHOD_AUTO else method
    fst[F_H] = h0
    fst[F_COST_IMPL] = fst[F_COST_DOPRI] = -1.0  # not measured yet
    return RunState(ist, fst, np.zeros(n), np.zeros(n_aux), np.zeros((N_HIST, n)))


# --- method switching (METHOD_AUTO) -------------------------------------------------------
LU_WORK = 3.0  # one LU factorisation + 3 solves of the 15x15 W, in right-hand-side calls
RETRY_SPAN = 5.0  # s: how long auto stays explicit after finding Rosenbrock dearer
COST_AGE = 20.0  # s: an implicit method's work figure older than this is measured again
IMPL_SPAN_MAX = 10.0  # s: the implicit span doubles each time it wins again, up to this
#                       (a BDF restart costs a few dozen steps at low order)
JAC_WORK = 4.0  # an analytic Jacobian, in right-hand-side calls (python -m auv_ppc.bench.jacobian)
# Hairer's stiffness detection, with the values of his dopri5 code: h |lambda| is estimated
# from the last two stages of each accepted step
STIFF_H_LAMBDA = 3.25  # h |lambda| beyond which the step is at the edge of DOPRI5's
#                        stability region (it meets the negative real axis near 3.3)
STIFF_STEPS = 15  # accepted steps at that edge before the problem counts as stiff (dopri5)
NONSTIFF_STEPS = 6  # consecutive steps inside it that clear the stiff count (dopri5)

# --- step-size control (both adaptive methods) --------------------------------------------
SAFETY = 0.9  # aim at 90 % of the optimal step, so the next one is rarely rejected (dopri5)
FAC_MIN = 0.2  # the step shrinks at most 5x per try: one wild estimate cannot collapse it
FAC_MAX = 5.0  # and grows at most 5x per step (dopri5 allows 10; more cautious here)
ERR_FLOOR = 1e-10  # error norm floor in the step formula, so an exact 0 gives a finite
#                   ratio (0 ** -0.2 is inf; FAC_MAX clips the ratio long before 1e-10)
ERR_FAILED = 1e10  # norm of a failed step (non-finite stage, singular W): rejected, and the
#                    retry shrinks by FAC_MIN (any norm above (SAFETY / FAC_MIN)^5 ~ 1.8e3 does)
DOPRI_ERR_EXPONENT = -0.2  # -1/(q + 1), q = 4: the order of Dormand-Prince's error estimate
ROS_ERR_EXPONENT = -1.0 / 3.0  # -1/(q + 1), q = 2: Rosenbrock 2(3) steps with its 2nd order
LAST_STEP_STRETCH = 1.01  # a step that would end within 1 % of t_end ends on it instead,
#                           so no sliver of a step is left for the end of the chunk

# --- finite-difference Jacobian (Rosenbrock) -----------------------------------------------
FD_REL = 1.5e-8  # relative increment ~ sqrt(eps) = 1.49e-8: balances the truncation error
#                  (~ increment) and the rounding error (~ eps / increment) of a forward difference
FD_Y_FLOOR = 1e-4  # |y_j| floor of the increment's scale: a state at 0 still moves by 1.5e-12
FD_T_FLOOR = 1e-3  # s, the same for t: the time derivative at t = 0 uses a 1.5e-11 s step

# --- Dormand-Prince 5(4) tableau (Dormand & Prince 1980): nodes C, stage weights A, the
# 5th-order weights B (the 7th, first-same-as-last stage is f at the new point), and the
# error weights E = B - B_hat against the embedded 4th-order solution ----------------------
DP_C2, DP_C3, DP_C4, DP_C5 = 0.2, 0.3, 0.8, 8.0 / 9.0
DP_A21 = 0.2
DP_A31, DP_A32 = 3.0 / 40.0, 9.0 / 40.0
DP_A41, DP_A42, DP_A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
DP_A51, DP_A52 = 19372.0 / 6561.0, -25360.0 / 2187.0
DP_A53, DP_A54 = 64448.0 / 6561.0, -212.0 / 729.0
DP_A61, DP_A62, DP_A63 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0
DP_A64, DP_A65 = 49.0 / 176.0, -5103.0 / 18656.0
DP_B1, DP_B3, DP_B4 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0  # B2 = 0
DP_B5, DP_B6 = -2187.0 / 6784.0, 11.0 / 84.0  # B7 = 0
DP_E1, DP_E3, DP_E4 = 71.0 / 57600.0, -71.0 / 16695.0, 71.0 / 1920.0  # E2 = 0
DP_E5, DP_E6, DP_E7 = -17253.0 / 339200.0, 22.0 / 525.0, -1.0 / 40.0

# --- Rosenbrock 2(3) of Shampine & Reichelt (1997), MATLAB's ode23s -----------------------
ROS_D = 1.0 / (2.0 + math.sqrt(2.0))  # gamma = 1/(2 + sqrt 2): the choice that makes it L-stable
ROS_E32 = 6.0 + math.sqrt(2.0)  # e32 of the third stage, from the order conditions

# --- BDF: the numerical differentiation formulas (NDF) of Klopfenstein (1971) and Shampine &
# Reichelt (1997), orders 1..5. The NDF of order k is the BDF of order k with the extra term
# kappa_k gamma_k (y_{n+1} - y_pred), which enlarges the stable step at the same order -------
BDF_MAX_ORDER = 5
N_HIST = BDF_MAX_ORDER + 3  # rows of ``hist``: the backward differences D_0 .. D_{k+2}
# kappa_k of Shampine & Reichelt's Table 1 (0 at order 5, where the NDF is the BDF)
NDF_KAPPA = np.array([0.0, -0.1850, -1.0 / 9.0, -0.0823, -0.0415, 0.0])
NDF_GAMMA = np.concatenate(([0.0], np.cumsum(1.0 / np.arange(1, BDF_MAX_ORDER + 1))))  # sum 1/j
NDF_ALPHA = (1.0 - NDF_KAPPA) * NDF_GAMMA  # the leading coefficient: h/alpha_k goes into W
NDF_ERR = NDF_KAPPA * NDF_GAMMA + 1.0 / np.arange(1, BDF_MAX_ORDER + 2)  # error constants
NEWTON_MAXITER = 4  # iterations before the step is retried (a new Jacobian, or h / 2)
NEWTON_FAIL_FACTOR = 0.5  # the step after a Newton failure with a current Jacobian
CRATE_FLOOR = 0.2  # the carried convergence rate decays at most 5x per iteration (LSODA's
#                    rule), so one lucky iteration does not let the next step skip its test
CRATE_NEW_JAC = 0.7  # the rate assumed after a new Jacobian, before one is measured
BDF_FAC_MAX = 10.0  # the step grows at most 10x at an order change (ode15s)
EPS = 2.220446049250313e-16  # float64 machine epsilon
LU_REUSE = 0.3  # W is refactorised only when h/alpha_k has moved more than 30 % (CVODE's dgmax)


@jit
def _err_norm(err: FloatArray, y0: FloatArray, y1: FloatArray, rtol: float, atol: float) -> float:
    acc = 0.0
    n = y0.shape[0]
    for i in range(n):
        sc = atol + rtol * max(abs(y0[i]), abs(y1[i]))
        q = err[i] / sc
        acc += q * q
    return math.sqrt(acc / n)


@jit
def _all_finite(a: FloatArray) -> bool:
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@jit
def _lu_factor(a: FloatArray, piv: IntArray) -> bool:
    """In-place LU with partial pivoting; returns False if singular."""
    n = a.shape[0]
    for k in range(n):
        m = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                m = i
        piv[k] = m
        if big == 0.0 or not math.isfinite(big):
            return False
        if m != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[m, j]
                a[m, j] = tmp
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            a[i, k] *= inv
            lik = a[i, k]
            if lik != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= lik * a[k, j]
    return True


@jit
def _lu_solve(a: FloatArray, piv: IntArray, b: FloatArray) -> None:
    """Solve in place with the factors of :func:`_lu_factor`."""
    n = a.shape[0]
    for k in range(n):
        m = piv[k]
        if m != k:
            tmp = b[k]
            b[k] = b[m]
            b[m] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@jit
def _record_bdf(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    rec: RecordGrid,
    ist: IntArray,
    t1: float,
    h: float,
    order: int,
    hist: FloatArray,
    ytmp: FloatArray,
    dtmp: FloatArray,
) -> None:
    """Write every record time in (t1 - h, t1] from the BDF's own interpolant.

    The differences D_j at t1 (spacing h) give Newton's backward form
    y(t) = D_0 + sum_j D_j prod_{m < j} (t - (t1 - m h)) / ((m + 1) h), of the method's order.
    """
    rec_t, rec_y, rec_aux = rec
    k = ist[I_REC]
    n = ytmp.shape[0]
    while k < rec_t.shape[0] and rec_t[k] <= t1:
        for i in range(n):
            ytmp[i] = hist[0, i]
        prod = 1.0
        for j in range(1, order + 1):
            prod *= (rec_t[k] - (t1 - (j - 1) * h)) / (j * h)
            for i in range(n):
                ytmp[i] += prod * hist[j, i]
        for i in range(n):
            rec_y[k, i] = ytmp[i]
        rhs(model, rec_t[k], ytmp, p, tab, dtmp, rec_aux[k])
        ist[I_RHS] += 1
        k += 1
    ist[I_REC] = k


@jit
def _rescale_history(
    hist: FloatArray, order: int, factor: float, r1: FloatArray, r2: FloatArray, r3: FloatArray
) -> None:
    """Rewrite D_0 .. D_order for a step ``factor`` times the old one (the same polynomial).

    With R(f)[i, j] = prod_{m = 1..i} (m - 1 - f j) / m, the new differences are
    (R(f) R(1))^T D (Shampine & Reichelt 1997, section 2.3). r1, r2, r3 are scratch.
    """
    k = order
    for j in range(k + 1):
        r1[0, j] = 1.0
        r2[0, j] = 1.0
        for i in range(1, k + 1):
            r1[i, j] = r1[i - 1, j] * (i - 1 - factor * j) / i
            r2[i, j] = r2[i - 1, j] * (i - 1 - j) / i
    for m in range(k + 1):
        for i in range(k + 1):
            acc = 0.0
            for q in range(k + 1):
                acc += r1[m, q] * r2[q, i]
            r3[m, i] = acc  # (R(f) R(1))[m, i]
    for c in range(hist.shape[1]):
        for i in range(k + 1):
            acc = 0.0
            for m in range(k + 1):
                acc += r3[m, i] * hist[m, c]
            r2[0, i] = acc  # R(1) is spent: its first row holds the new column
        for i in range(k + 1):
            hist[i, c] = r2[0, i]


@jit
def _rms(a: FloatArray, scale: FloatArray) -> float:
    acc = 0.0
    n = a.shape[0]
    for i in range(n):
        q = a[i] / scale[i]
        acc += q * q
    return math.sqrt(acc / n)


@jit
def _jacobian(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    fy: FloatArray,
    jac: FloatArray,
    ftmp: FloatArray,
    aux_tmp: FloatArray,
    ist: IntArray,
) -> None:
    """df/dy at (t, y): the model's own, or forward differences around ``fy`` = f(t, y)."""
    ist[I_JAC] += 1
    if jacobian(model, t, y, p, tab, jac):
        ist[I_AJAC] += 1
        return
    n = y.shape[0]
    for j in range(n):
        dj = FD_REL * max(abs(y[j]), FD_Y_FLOOR)
        yj = y[j]
        y[j] = yj + dj
        rhs(model, t, y, p, tab, ftmp, aux_tmp)
        y[j] = yj
        for i in range(n):
            jac[i, j] = (ftmp[i] - fy[i]) / dj
    ist[I_RHS] += n


@jit
def _refresh(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    ist: IntArray,
) -> None:
    """f0, aux = f(t, y): at the start of a call without them, and after BDF steps, which
    leave them at the last Newton iterate."""
    rhs(model, t, y, p, tab, f0, aux)
    ist[I_RHS] += 1


@jit
def _work(ist: IntArray) -> float:
    return float(ist[I_RHS]) + LU_WORK * float(ist[I_LU]) + JAC_WORK * float(ist[I_AJAC])


@jit
def _switch(ist: IntArray, fst: FloatArray, sub: int, t: float) -> None:
    """Hand over to ``sub``, recording the work rate of the method being left."""
    span = t - fst[F_T_SWITCH]
    if span > 0.0:
        rate = (_work(ist) - fst[F_WORK_SWITCH]) / span
        if ist[I_SUB] == METHOD_ROS or ist[I_SUB] == METHOD_BDF:
            fst[F_COST_IMPL] = rate
            fst[F_T_COST_IMPL] = t
        else:
            fst[F_COST_DOPRI] = rate
    fst[F_WORK_SWITCH] = _work(ist)
    ist[I_SUB] = sub
    ist[I_HIST_OK] = 0  # a BDF span starts from a fresh history
    ist[I_STIFF] = 0
    ist[I_NONSTIFF] = 0
    ist[I_SWITCHES] += 1
    fst[F_T_SWITCH] = t


# --- the steppers ---------------------------------------------------------------------------
# what became of a stepper's span, besides the ST_* endings of advance
SPAN_ON = -1  # the stepper goes on (its loop returns it at the call's end or step budget)
SPAN_SWITCHED = -2  # the auto method handed over after an accepted step: go on with ist[I_SUB]
SPAN_RETRY_BDF = -3  # Dormand-Prince handed over in mid-step: BDF retries the rejected step, of h

# ws.state slots: what one advance call carries from stepper to stepper, and no further
S_NEED_JAC = 0  # 1: the next implicit step evaluates a Jacobian first (none is carried between calls)
S_F0_STALE = 1  # 1 after BDF steps, which do not evaluate f at the accepted point
N_STATE_SLOTS = 2


class Workspace(NamedTuple):
    """Scratch of one :func:`advance` call, shared by the steppers (the Jacobian is: a
    Rosenbrock one may serve BDF after a hand-over, as an old one, until Newton stalls)."""

    k1: FloatArray  # stages; each stepper's docstring says what it keeps in which
    k2: FloatArray
    k3: FloatArray
    k4: FloatArray
    k5: FloatArray
    k6: FloatArray
    k7: FloatArray  # f at the end of an accepted one-step step (the next step's f0)
    yt: FloatArray  # a stage's state, then the interpolated state of a record row
    ynew: FloatArray  # the end state of the step attempted
    err: FloatArray  # the local error estimate
    dtmp: FloatArray  # f at a record row (not kept)
    aux_new: FloatArray  # the model's outputs at the last state evaluated
    jac: FloatArray  # n x n, df/dy
    piv: IntArray  # the row exchanges of the factorised W
    ft: FloatArray  # Rosenbrock: df/dt, by a forward difference
    wmat: FloatArray  # n x n, W = I - gamma J, then its LU factors
    scale: FloatArray  # BDF: atol + rtol |y|
    dcor: FloatArray  # BDF: the corrector's total change y_new - y_pred
    r1: FloatArray  # N_HIST x N_HIST: BDF's history rescaling
    r2: FloatArray
    r3: FloatArray
    state: IntArray  # the S_* slots


class Chunk(NamedTuple):
    """What one :func:`advance` call works on, handed to each stepper it runs."""

    prob: Problem
    t_end: float  # s, where the call ends
    steps0: int  # ist[I_STEPS] when the call started: it may take ``max_steps`` more
    y: FloatArray  # the state, advanced in place
    cfg: IntegratorConfig
    run: RunState
    rec: RecordGrid
    ws: Workspace


@jit
def _workspace(n: int, n_aux: int) -> Workspace:
    """The scratch of an :func:`advance` call: no Jacobian yet."""
    state = np.zeros(N_STATE_SLOTS, dtype=np.int64)
    state[S_NEED_JAC] = 1
    return Workspace(
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n_aux),
        np.empty((n, n)),
        np.empty(n, dtype=np.int64),
        np.empty(n),
        np.empty((n, n)),
        np.empty(n),
        np.empty(n),
        np.empty((N_HIST, N_HIST)),
        np.empty((N_HIST, N_HIST)),
        np.empty((N_HIST, N_HIST)),
        state,
    )


@jit
def _first_try(t: float, t_end: float, h: float, h_max: float) -> tuple[float, bool]:
    """The step to try first from t, and whether it is the chunk's last: a step that would end
    within LAST_STEP_STRETCH of t_end ends on it."""
    hs = min(h, h_max)
    if t + hs >= t_end or t + LAST_STEP_STRETCH * hs >= t_end:
        return t_end - t, True
    return hs, False


@jit
def _grown(h: float, hs: float, en: float, exponent: float, last: bool) -> float:
    """The next step after an accepted one of ``hs`` with error norm ``en`` (the one-step
    methods); after the chunk's last step (``last``), no longer than the step ``h`` before it."""
    factor: float = min(FAC_MAX, max(FAC_MIN, SAFETY * max(en, ERR_FLOOR) ** exponent))
    h_next = hs * factor
    return min(h, h_next) if last else h_next


@jit
def _shrunk(ist: IntArray, hs: float, en: float, exponent: float) -> float:
    """The retry after a rejected step of ``hs`` with error norm ``en`` (the one-step
    methods), the rejection counted in ist[I_REJECTED]."""
    ist[I_REJECTED] += 1
    factor: float = max(FAC_MIN, SAFETY * en**exponent)
    return hs * factor


@jit
def _span_over(t: float, cfg: IntegratorConfig, ist: IntArray, fst: FloatArray) -> bool:
    """METHOD_AUTO on an implicit method: whether its span has ended (Rosenbrock's over the
    start, BDF's after a hand-over), so it hands back to Dormand-Prince."""
    span = cfg.stiff_start if ist[I_SWITCHES] == 0 else fst[F_IMPL_SPAN]
    over: bool = t - fst[F_T_SWITCH] >= span
    return over


@jit
def _dopri_hands_over(t: float, h: float, cfg: IntegratorConfig, ist: IntArray, fst: FloatArray) -> bool:
    """METHOD_AUTO on Dormand-Prince, after an accepted step whose successor is ``h``: whether
    it hands over to BDF (the step is below ``h_stiff``; or stiffness is detected and the
    implicit method's measured work is the lower, or stale). Staying, it waits RETRY_SPAN
    before asking again."""
    hand_over = h < cfg.h_stiff
    if not hand_over and ist[I_STIFF] >= STIFF_STEPS and t >= fst[F_RETRY_T]:
        span = t - fst[F_T_SWITCH]
        rate = (_work(ist) - fst[F_WORK_SWITCH]) / span if span > 0.0 else 0.0
        stale = t - fst[F_T_COST_IMPL] > COST_AGE
        hand_over = fst[F_COST_IMPL] < 0.0 or stale or fst[F_COST_IMPL] < rate
        if not hand_over:
            fst[F_IMPL_SPAN] = cfg.stiff_span
            fst[F_RETRY_T] = t + RETRY_SPAN
            ist[I_STIFF] = 0
        elif fst[F_COST_IMPL] >= 0.0 and not stale:
            # the implicit method won again: stay on it longer this time
            fst[F_IMPL_SPAN] = min(2.0 * fst[F_IMPL_SPAN], IMPL_SPAN_MAX)
    return hand_over


@jit
def _step_to(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    rec: RecordGrid,
    ist: IntArray,
    t0: float,
    y0: FloatArray,
    f0: FloatArray,
    t1: float,
    y1: FloatArray,
    f1: FloatArray,
    ytmp: FloatArray,
    dtmp: FloatArray,
) -> None:
    """A one-step method's accepted step from (t0, y0) to (t1, y1), counted in ist[I_STEPS]:
    every record time in (t0, t1] written by cubic Hermite interpolation, then y0, f0 moved to
    the step's end (= y1, f1; the model's outputs there are the stepper's to move)."""
    rec_t, rec_y, rec_aux = rec
    h = t1 - t0
    k = ist[I_REC]
    n = y0.shape[0]
    while k < rec_t.shape[0] and rec_t[k] <= t1:
        th = (rec_t[k] - t0) / h if h > 0.0 else 1.0
        th2 = th * th
        th3 = th2 * th
        # the cubic Hermite basis on [0, 1] (values at both ends, slopes scaled by h)
        h00 = 2.0 * th3 - 3.0 * th2 + 1.0
        h10 = th3 - 2.0 * th2 + th
        h01 = -2.0 * th3 + 3.0 * th2
        h11 = th3 - th2
        for i in range(n):
            ytmp[i] = h00 * y0[i] + h10 * h * f0[i] + h01 * y1[i] + h11 * h * f1[i]
            rec_y[k, i] = ytmp[i]
        rhs(model, rec_t[k], ytmp, p, tab, dtmp, rec_aux[k])
        ist[I_RHS] += 1
        k += 1
    ist[I_REC] = k
    ist[I_STEPS] += 1
    for i in range(n):
        f0[i] = f1[i]
    for i in range(n):
        y0[i] = y1[i]


@jit
def _span_status(code: int, switched: bool, ist: IntArray) -> int:
    """After an accepted step, the model's stop ``code`` there and whether the auto method
    handed over: ST_EVENT (the code kept in ist[I_EVENT]), SPAN_SWITCHED or SPAN_ON."""
    if code != 0:
        ist[I_EVENT] = code
        return ST_EVENT
    return SPAN_SWITCHED if switched else SPAN_ON


@jit
def _rk4_steps(chunk: Chunk, t: float, h: float) -> tuple[int, float, float]:
    """Classical Runge-Kutta steps of the fixed ``h`` (nodes 1/2, 1/2, 1 and weights
    (1, 2, 2, 1) / 6) from t, as "Structure" says; ST_NONFINITE where a step's end state or f
    there is not finite (RK4 cannot shrink its step)."""
    prob, t_end, steps0, y, cfg, run, rec, ws = chunk
    model, p, tab = prob
    ist, f0, aux = run.ist, run.f0, run.aux
    k2, k3, k4, k7, yt, ynew, aux_new, dtmp = ws.k2, ws.k3, ws.k4, ws.k7, ws.yt, ws.ynew, ws.aux_new, ws.dtmp
    n = y.shape[0]
    status = SPAN_ON
    while status == SPAN_ON and t < t_end and ist[I_STEPS] - steps0 < cfg.max_steps:
        hs, last = _first_try(t, t_end, h, cfg.h_max)
        for i in range(n):
            yt[i] = y[i] + 0.5 * hs * f0[i]
        rhs(model, t + 0.5 * hs, yt, p, tab, k2, aux_new)
        for i in range(n):
            yt[i] = y[i] + 0.5 * hs * k2[i]
        rhs(model, t + 0.5 * hs, yt, p, tab, k3, aux_new)
        for i in range(n):
            yt[i] = y[i] + hs * k3[i]
        rhs(model, t + hs, yt, p, tab, k4, aux_new)
        for i in range(n):
            ynew[i] = y[i] + hs / 6.0 * (f0[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        rhs(model, t + hs, ynew, p, tab, k7, aux_new)
        ist[I_RHS] += 4
        if not (_all_finite(ynew) and _all_finite(k7)):
            return ST_NONFINITE, t, h
        t_new = t_end if last else t + hs
        _step_to(model, p, tab, rec, ist, t, y, f0, t_new, ynew, k7, yt, dtmp)
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        t = t_new
        status = _span_status(stop(model, t, y, aux, p), False, ist)
    return status, t, h


@jit
def _dopri_steps(chunk: Chunk, t: float, h: float) -> tuple[int, float, float]:
    """Dormand-Prince 5(4) steps from t, as "Structure" says (k2 .. k6 the stages, k7 f at
    the end: first same as last). Each accepted step feeds Hairer's stiffness count
    (ist[I_STIFF], ist[I_NONSTIFF]); under METHOD_AUTO a rejected step below ``h_stiff`` is
    retried by BDF (SPAN_RETRY_BDF), and an accepted one may hand over (:func:`_dopri_hands_over`).
    """
    prob, t_end, steps0, y, cfg, run, rec, ws = chunk
    model, p, tab = prob
    ist, fst, f0, aux = run.ist, run.fst, run.f0, run.aux
    k2, k3, k4, k5, k6, k7 = ws.k2, ws.k3, ws.k4, ws.k5, ws.k6, ws.k7
    yt, ynew, err, aux_new, dtmp = ws.yt, ws.ynew, ws.err, ws.aux_new, ws.dtmp
    n = y.shape[0]
    status = SPAN_ON
    while status == SPAN_ON and t < t_end and ist[I_STEPS] - steps0 < cfg.max_steps:
        hs, last = _first_try(t, t_end, h, cfg.h_max)
        while True:
            for i in range(n):
                yt[i] = y[i] + hs * (DP_A21 * f0[i])
            rhs(model, t + DP_C2 * hs, yt, p, tab, k2, aux_new)
            for i in range(n):
                yt[i] = y[i] + hs * (DP_A31 * f0[i] + DP_A32 * k2[i])
            rhs(model, t + DP_C3 * hs, yt, p, tab, k3, aux_new)
            for i in range(n):
                yt[i] = y[i] + hs * (DP_A41 * f0[i] + DP_A42 * k2[i] + DP_A43 * k3[i])
            rhs(model, t + DP_C4 * hs, yt, p, tab, k4, aux_new)
            for i in range(n):
                yt[i] = y[i] + hs * (DP_A51 * f0[i] + DP_A52 * k2[i] + DP_A53 * k3[i] + DP_A54 * k4[i])
            rhs(model, t + DP_C5 * hs, yt, p, tab, k5, aux_new)
            for i in range(n):
                yt[i] = y[i] + hs * (
                    DP_A61 * f0[i] + DP_A62 * k2[i] + DP_A63 * k3[i] + DP_A64 * k4[i] + DP_A65 * k5[i]
                )
            rhs(model, t + hs, yt, p, tab, k6, aux_new)
            for i in range(n):
                ynew[i] = y[i] + hs * (
                    DP_B1 * f0[i] + DP_B3 * k3[i] + DP_B4 * k4[i] + DP_B5 * k5[i] + DP_B6 * k6[i]
                )
            rhs(model, t + hs, ynew, p, tab, k7, aux_new)
            ist[I_RHS] += 6
            for i in range(n):
                err[i] = hs * (
                    DP_E1 * f0[i]
                    + DP_E3 * k3[i]
                    + DP_E4 * k4[i]
                    + DP_E5 * k5[i]
                    + DP_E6 * k6[i]
                    + DP_E7 * k7[i]
                )
            en = _err_norm(err, y, ynew, cfg.rtol, cfg.atol)
            if not (math.isfinite(en) and _all_finite(k7)):
                en = ERR_FAILED
            if en <= 1.0:
                break
            hs = _shrunk(ist, hs, en, DOPRI_ERR_EXPONENT)
            last = False
            if hs < cfg.h_min or not math.isfinite(hs):
                return ST_UNDERFLOW, t, hs
            if cfg.method == METHOD_AUTO and hs < cfg.h_stiff:
                _switch(ist, fst, METHOD_BDF, t)
                return SPAN_RETRY_BDF, t, hs
        # Hairer's stiffness detection: h |lambda| from the last two stages
        num = 0.0
        den = 0.0
        for i in range(n):
            num += (k7[i] - k6[i]) ** 2
            den += (ynew[i] - yt[i]) ** 2
        if den > 0.0 and hs * math.sqrt(num / den) > STIFF_H_LAMBDA:
            ist[I_NONSTIFF] = 0
            ist[I_STIFF] += 1
        else:
            ist[I_NONSTIFF] += 1
            if ist[I_NONSTIFF] >= NONSTIFF_STEPS:
                ist[I_STIFF] = 0
        h = _grown(h, hs, en, DOPRI_ERR_EXPONENT, last)
        t_new = t_end if last else t + hs
        _step_to(model, p, tab, rec, ist, t, y, f0, t_new, ynew, k7, yt, dtmp)
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        t = t_new
        switched = cfg.method == METHOD_AUTO and _dopri_hands_over(t, h, cfg, ist, fst)
        if switched:
            _switch(ist, fst, METHOD_BDF, t)
        status = _span_status(stop(model, t, y, aux, p), switched, ist)
    return status, t, h


@jit
def _ros_steps(chunk: Chunk, t: float, h: float) -> tuple[int, float, float]:
    """Steps of the Rosenbrock 2(3) pair of Shampine & Reichelt (1997) from t, as "Structure"
    says:

        W = I - h d J;  k1 = W^-1 (F0 + h d T);  F1 = f(t + h/2, y + h k1 / 2);
        k2 = W^-1 (F1 - k1) + k1;  y_new = y + h k2;  F2 = f(t + h, y_new);
        k3 = W^-1 (F2 - e32 (k2 - F1) - 2 (k1 - F0) + h d T);
        error = h/6 (k1 - 2 k2 + k3)   (d = ROS_D, e32 = ROS_E32)

    (the method's k1, k2, k3 in k1, k4, k5; F1 in k2, F2 in k7). J and T are evaluated at
    (t, y) when asked for (state[S_NEED_JAC]) or ``jac_every`` steps old; a rejection asks for
    a fresh Jacobian if the one used was not. Under METHOD_AUTO it hands over to
    Dormand-Prince when its span is over (:func:`_span_over`).
    """
    prob, t_end, steps0, y, cfg, run, rec, ws = chunk
    model, p, tab = prob
    ist, fst, f0, aux = run.ist, run.fst, run.f0, run.aux
    k1, k2, k3, k4, k5, k7 = ws.k1, ws.k2, ws.k3, ws.k4, ws.k5, ws.k7
    yt, ynew, err, aux_new, dtmp = ws.yt, ws.ynew, ws.err, ws.aux_new, ws.dtmp
    ft, jac, wmat, piv, state = ws.ft, ws.jac, ws.wmat, ws.piv, ws.state
    n = y.shape[0]
    status = SPAN_ON
    while status == SPAN_ON and t < t_end and ist[I_STEPS] - steps0 < cfg.max_steps:
        hs, last = _first_try(t, t_end, h, cfg.h_max)
        while True:
            if state[S_NEED_JAC] != 0 or ist[I_JAC_AGE] >= cfg.jac_every:
                # the Jacobian at (t, y), and the time derivative T by a forward difference
                _jacobian(model, p, tab, t, y, f0, jac, k7, aux_new, ist)
                dtt = FD_REL * max(abs(t), FD_T_FLOOR)
                rhs(model, t + dtt, y, p, tab, k7, aux_new)
                for i in range(n):
                    ft[i] = (k7[i] - f0[i]) / dtt
                ist[I_RHS] += 1
                ist[I_JAC_AGE] = 0
                state[S_NEED_JAC] = 0
            hd = hs * ROS_D
            for i in range(n):
                for j in range(n):
                    wmat[i, j] = -hd * jac[i, j]
                wmat[i, i] += 1.0
            en = ERR_FAILED  # unless W factorises
            ist[I_LU] += 1
            if _lu_factor(wmat, piv):
                for i in range(n):
                    k1[i] = f0[i] + hd * ft[i]
                _lu_solve(wmat, piv, k1)
                for i in range(n):
                    yt[i] = y[i] + 0.5 * hs * k1[i]
                rhs(model, t + 0.5 * hs, yt, p, tab, k2, aux_new)  # F1
                for i in range(n):
                    k3[i] = k2[i] - k1[i]
                _lu_solve(wmat, piv, k3)
                for i in range(n):
                    k4[i] = k3[i] + k1[i]  # the method's k2
                    ynew[i] = y[i] + hs * k4[i]
                rhs(model, t + hs, ynew, p, tab, k7, aux_new)  # F2, reused as the next F0
                for i in range(n):
                    k5[i] = k7[i] - ROS_E32 * (k4[i] - k2[i]) - 2.0 * (k1[i] - f0[i]) + hd * ft[i]
                _lu_solve(wmat, piv, k5)  # the method's k3
                for i in range(n):
                    err[i] = hs / 6.0 * (k1[i] - 2.0 * k4[i] + k5[i])
                ist[I_RHS] += 2
                en = _err_norm(err, y, ynew, cfg.rtol, cfg.atol)
                if not (math.isfinite(en) and _all_finite(k7) and _all_finite(ynew)):
                    en = ERR_FAILED
            if en <= 1.0:
                break
            hs = _shrunk(ist, hs, en, ROS_ERR_EXPONENT)
            last = False
            # a stale Jacobian may be why: refresh it before the retry
            state[S_NEED_JAC] = 1 if ist[I_JAC_AGE] > 0 else 0
            if hs < cfg.h_min or not math.isfinite(hs):
                return ST_UNDERFLOW, t, hs
        ist[I_JAC_AGE] += 1
        h = _grown(h, hs, en, ROS_ERR_EXPONENT, last)
        t_new = t_end if last else t + hs
        _step_to(model, p, tab, rec, ist, t, y, f0, t_new, ynew, k7, yt, dtmp)
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        t = t_new
        switched = cfg.method == METHOD_AUTO and _span_over(t, cfg, ist, fst)
        if switched:
            _switch(ist, fst, METHOD_DOPRI, t)
        status = _span_status(stop(model, t, y, aux, p), switched, ist)
    return status, t, h


@jit
def _bdf_steps(chunk: Chunk, t: float, h: float, retry: bool) -> tuple[int, float, float]:
    """Steps of the NDF of order ist[I_ORDER] from t, as "Structure" says (``retry``: the first
    attempt is the step ``h`` Dormand-Prince was rejected with, not a fresh one).

    A step starts from the differences in ``hist`` (afresh at order 1 when ist[I_HIST_OK] is
    clear, rescaled when the step is not the one they are spaced by); W = I - (h/alpha_k) J
    is factorised again only when h/alpha_k has moved more than LU_REUSE, J evaluated when
    asked for or ``jac_every`` steps old. The corrector: from the predictor
    y_pred = sum_{j <= k} D_j, a simplified Newton iteration on d - c f(t + h, y_pred + d) +
    psi = 0, psi = sum_{1..k} gamma_j D_j / alpha_k (d in dcor). Newton failing on a Jacobian
    from another point retries the same step with one at (t, y); on a current one it halves
    the step. An accepted step moves the differences to its end and, after ``k + 1`` steps of
    equal size, takes the order k - 1, k or k + 1 that allows the longest step. f is not
    evaluated at the accepted point (state[S_F0_STALE]): the record rows come from the
    method's own interpolant and aux from the last Newton iterate. Under METHOD_AUTO it
    hands over to Dormand-Prince when its span is over (:func:`_span_over`).
    """
    prob, t_end, steps0, y, cfg, run, rec, ws = chunk
    model, p, tab = prob
    ist, fst, f0, aux, hist = run
    k5, k6, k7, yt, ynew, err, aux_new = ws.k5, ws.k6, ws.k7, ws.yt, ws.ynew, ws.err, ws.aux_new
    jac, wmat, piv, scale, dcor, dtmp, state = ws.jac, ws.wmat, ws.piv, ws.scale, ws.dcor, ws.dtmp, ws.state
    r1, r2, r3 = ws.r1, ws.r2, ws.r3
    rtol, atol = cfg.rtol, cfg.atol
    newton_tol = max(10.0 * EPS / rtol, 0.03)
    n = y.shape[0]
    lu_c = -1.0  # the h/alpha_k that W = I - (h/alpha_k) J is factorised for (<= 0: none)
    jac_at_point = False  # the Jacobian was evaluated at the current (t, y)
    status = SPAN_ON
    while status == SPAN_ON and t < t_end and ist[I_STEPS] - steps0 < cfg.max_steps:
        if retry:
            hs, last = h, False
            retry = False
        else:
            hs, last = _first_try(t, t_end, h, cfg.h_max)
        en, safety = ERR_FAILED, SAFETY  # the accepted attempt's error norm and safety factor
        while True:
            if ist[I_HIST_OK] == 0:
                # a fresh history at order 1: D_0 = y, D_1 = h f(t, y)
                for i in range(n):
                    hist[0, i] = y[i]
                    hist[1, i] = hs * f0[i]
                ist[I_ORDER] = 1
                ist[I_EQUAL] = 0
                ist[I_HIST_OK] = 1
                fst[F_H_HIST] = hs
                fst[F_CRATE] = CRATE_NEW_JAC
                lu_c = -1.0
            elif hs != fst[F_H_HIST]:
                _rescale_history(hist, int(ist[I_ORDER]), hs / fst[F_H_HIST], r1, r2, r3)
                fst[F_H_HIST] = hs
                ist[I_EQUAL] = 0
            order = int(ist[I_ORDER])
            c = hs / NDF_ALPHA[order]
            if state[S_NEED_JAC] != 0 or ist[I_JAC_AGE] >= cfg.jac_every:
                # refreshed when Newton stalls, and at least every jac_every steps: a Newton that
                # converges in one iteration on the carried rate never measures the rate again,
                # so a Jacobian could otherwise go stale unseen
                if state[S_F0_STALE] != 0:
                    _refresh(model, p, tab, t, y, f0, aux, ist)
                    state[S_F0_STALE] = 0
                _jacobian(model, p, tab, t, y, f0, jac, k7, aux_new, ist)
                state[S_NEED_JAC] = 0
                jac_at_point = True
                ist[I_JAC_AGE] = 0
                lu_c = -1.0
                fst[F_CRATE] = CRATE_NEW_JAC
            if lu_c <= 0.0 or abs(c / lu_c - 1.0) > LU_REUSE:
                for i in range(n):
                    for j in range(n):
                        wmat[i, j] = -c * jac[i, j]
                    wmat[i, i] += 1.0
                ist[I_LU] += 1
                lu_c = c if _lu_factor(wmat, piv) else -1.0
            # W may be factorised for an h/alpha_k within LU_REUSE of c: the iteration uses c
            # itself, so it converges to the same corrector, a little slower
            converged = False
            it = 0
            if lu_c > 0.0:
                # predictor y_pred = sum_{j <= k} D_j; psi = sum_{1..k} gamma_j D_j / alpha_k
                for i in range(n):
                    acc = 0.0
                    ps = 0.0
                    for j in range(order + 1):
                        acc += hist[j, i]
                        ps += NDF_GAMMA[j] * hist[j, i]
                    ynew[i] = acc
                    k6[i] = ps / NDF_ALPHA[order]  # psi
                    scale[i] = atol + rtol * abs(acc)
                    dcor[i] = 0.0
                dn_old = -1.0
                crate = fst[F_CRATE]
                for it in range(NEWTON_MAXITER):
                    rhs(model, t + hs, ynew, p, tab, k7, aux_new)
                    ist[I_RHS] += 1
                    if not _all_finite(k7):
                        break
                    for i in range(n):
                        k5[i] = c * k7[i] - k6[i] - dcor[i]
                    _lu_solve(wmat, piv, k5)
                    dn = _rms(k5, scale)
                    if not math.isfinite(dn):
                        break
                    if dn_old > 0.0:
                        rate = dn / dn_old
                        crate = max(CRATE_FLOOR * crate, rate)
                        if rate >= 1.0 or rate ** (NEWTON_MAXITER - it) / (1.0 - rate) * dn > newton_tol:
                            break  # diverging, or too slow to converge in the iterations left
                    else:
                        rate = crate  # the first iteration is judged by the carried rate
                    for i in range(n):
                        ynew[i] += k5[i]
                        dcor[i] += k5[i]
                    if dn == 0.0 or (rate < 1.0 and rate / (1.0 - rate) * dn < newton_tol):
                        converged = True
                        break
                    dn_old = dn
                fst[F_CRATE] = crate
            if not converged and not jac_at_point:
                state[S_NEED_JAC] = 1  # retry the same step with a fresh Jacobian
                continue
            if converged:
                for i in range(n):
                    err[i] = NDF_ERR[order] * dcor[i]
                    scale[i] = atol + rtol * abs(ynew[i])
                en = _rms(err, scale)
                safety = SAFETY * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + it + 1)
                if en <= 1.0:
                    break
                hs = hs * max(FAC_MIN, safety * en ** (-1.0 / (order + 1)))
            else:
                hs = hs * NEWTON_FAIL_FACTOR
                lu_c = -1.0
            ist[I_REJECTED] += 1
            last = False
            if hs < cfg.h_min or not math.isfinite(hs):
                return ST_UNDERFLOW, t, hs
        # accepted: D_{k+2} = d - D_{k+1}; D_{k+1} = d; D_i += D_{i+1}, i = k .. 0
        for i in range(n):
            hist[order + 2, i] = dcor[i] - hist[order + 1, i]
            hist[order + 1, i] = dcor[i]
        for j in range(order, -1, -1):
            for i in range(n):
                hist[j, i] += hist[j + 1, i]
        ist[I_EQUAL] += 1
        ist[I_JAC_AGE] += 1
        jac_at_point = False
        h_next = hs
        if ist[I_EQUAL] >= order + 1:
            # order k - 1, k or k + 1, whichever allows the longest step
            best = max(en, ERR_FLOOR) ** (-1.0 / (order + 1))
            new_order = order
            if order > 1:
                for i in range(n):
                    err[i] = NDF_ERR[order - 1] * hist[order, i]
                fm = max(_rms(err, scale), ERR_FLOOR) ** (-1.0 / order)
                if fm > best:
                    best = fm
                    new_order = order - 1
            if order < BDF_MAX_ORDER:
                for i in range(n):
                    err[i] = NDF_ERR[order + 1] * hist[order + 2, i]
                fp = max(_rms(err, scale), ERR_FLOOR) ** (-1.0 / (order + 2))
                if fp > best:
                    best = fp
                    new_order = order + 1
            h_next = hs * min(BDF_FAC_MAX, safety * best)
            ist[I_ORDER] = new_order
        h = min(h, h_next) if last else h_next
        ist[I_STEPS] += 1
        t_new = t_end if last else t + hs
        # f is not evaluated at the accepted point: aux comes from the last Newton iterate,
        # within the Newton tolerance (a fraction of the error tolerance) of it
        _record_bdf(model, p, tab, rec, ist, t_new, hs, order, hist, yt, dtmp)
        state[S_F0_STALE] = 1
        t = t_new
        for i in range(n):
            y[i] = ynew[i]
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        switched = cfg.method == METHOD_AUTO and _span_over(t, cfg, ist, fst)
        if switched:
            _refresh(model, p, tab, t, y, f0, aux, ist)
            state[S_F0_STALE] = 0
            _switch(ist, fst, METHOD_DOPRI, t)
        status = _span_status(stop(model, t, y, aux, p), switched, ist)
    return status, t, h


@jit
def advance(
    prob: Problem,
    t: float,
    t_end: float,
    y: FloatArray,
    cfg: IntegratorConfig,
    run: RunState,
    rec: RecordGrid,
) -> tuple[int, float]:
    """Advance ``y`` (in place) from t to t_end as ``cfg`` (:class:`IntegratorConfig`) says.
    Returns (status, t_reached).

    ``prob`` is the model (:class:`Problem`); ``run`` (:class:`RunState`) what the run carries
    between calls: ``f0``/``aux`` hold f(t, y) and its aux outputs when ``fst[F_HAVE_F0]`` is
    set (clearing it, as a change of ``p`` must, also restarts the BDF history) and ``hist``
    the BDF's differences; record rows of ``rec`` are written from ``ist[I_REC]`` on.

    The stepper of the current method runs until the call ends or the auto method hands
    over; then the stepper of the method handed to goes on from there.
    """
    ist, fst, f0, aux = run.ist, run.fst, run.f0, run.aux
    if fst[F_HAVE_F0] == 0.0:
        _refresh(prob.model, prob.p, prob.tab, t, y, f0, aux, ist)
        fst[F_HAVE_F0] = 1.0
        ist[I_HIST_OK] = 0  # p changed (or the run starts): the BDF history is void
        if not _all_finite(f0):
            return ST_NONFINITE, t
    if fst[F_IMPL_SPAN] <= 0.0:
        fst[F_IMPL_SPAN] = cfg.stiff_span
    h = fst[F_H]
    if cfg.method == METHOD_RK4 or h <= 0.0:
        h = cfg.h0
    chunk = Chunk(prob, t_end, ist[I_STEPS], y, cfg, run, rec, _workspace(y.shape[0], aux.shape[0]))
    status = SPAN_SWITCHED  # to start with the method now current
    while status == SPAN_SWITCHED or status == SPAN_RETRY_BDF:
        sub = int(ist[I_SUB]) if cfg.method == METHOD_AUTO else cfg.method
        if sub == METHOD_RK4:
            status, t, h = _rk4_steps(chunk, t, h)
        elif sub == METHOD_DOPRI:
            status, t, h = _dopri_steps(chunk, t, h)
        elif sub == METHOD_BDF:
            status, t, h = _bdf_steps(chunk, t, h, status == SPAN_RETRY_BDF)
        else:
            status, t, h = _ros_steps(chunk, t, h)
    if status == SPAN_ON:  # the stepper's loop ended: the call's end, or its step budget
        status = ST_OK if t >= t_end else ST_MAX_STEPS
    # the next call's first step; f0, aux left at f(t, y) (after BDF steps they are not)
    fst[F_H] = h
    if chunk.ws.state[S_F0_STALE] != 0:
        _refresh(prob.model, prob.p, prob.tab, t, y, f0, aux, ist)
    return status, t
