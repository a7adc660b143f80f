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
One function per method attempts one step from (t, y) and says what came of it (accepted,
with the next step; rejected, with the retry's step; or, for BDF, retry with a fresh
Jacobian): :func:`_rk4_step`, :func:`_dopri_step`, :func:`_ros_step`, :func:`_bdf_step`,
chosen per attempt by :func:`_step`. :func:`advance` owns the step loop: the last step of a
chunk, rejections down to ``h_min``, the record grid (:func:`_record`, :func:`_record_bdf`),
the model's stop test and the endings; :func:`_auto_choose` is the auto method's hand-over
policy. A call's scratch, and the Jacobian the implicit methods share within it, is a
:class:`Workspace`. The functions of one step are compiled into :func:`advance`
(``jit_inline``, see :mod:`sim_core._jit`), so the split costs no time per step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from sim_core._jit import jit, jit_inline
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
def _record(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    rec_t: FloatArray,
    rec_y: FloatArray,
    rec_aux: FloatArray,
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
    """Write every record time in (t0, t1] by cubic Hermite interpolation."""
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


@jit
def _record_bdf(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    rec_t: FloatArray,
    rec_y: FloatArray,
    rec_aux: FloatArray,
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


# --- one attempted step ---------------------------------------------------------------------
# what a stepper's attempt came to
ACCEPTED = 0  # the step holds: its end state is in ws.ynew (and f there in ws.k7, but BDF)
REJECTED = 1  # retry from the same point with the step the stepper returned
RETRY = 2  # retry the same step (BDF: its Newton iteration failed on an old Jacobian)
FAILED = 3  # the state or its derivative is not finite (RK4, which cannot shrink its step)

# ws.state slots: what one advance call carries from step to step, and no further
(
    S_NEED_JAC,  # 1: the next implicit step evaluates a Jacobian first
    S_JAC_AT_POINT,  # BDF: 1 while the Jacobian was evaluated at the current (t, y)
    S_F0_STALE,  # 1 after BDF steps, which do not evaluate f at the accepted point
    S_ORDER,  # BDF: the order of the step being taken
) = range(4)
N_STATE_SLOTS = 4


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
    lu_for: FloatArray  # BDF, one entry: the h/alpha_k that wmat is factorised for (<= 0: none)


@jit_inline
def _workspace(n: int, n_aux: int) -> Workspace:
    """The scratch of an :func:`advance` call: no Jacobian yet, nothing factorised."""
    state = np.zeros(N_STATE_SLOTS, dtype=np.int64)
    state[S_NEED_JAC] = 1  # no Jacobian is carried between calls
    state[S_ORDER] = 1
    lu_for = np.full(1, -1.0)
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
        lu_for,
    )


@jit
def _grown(hs: float, en: float, exponent: float) -> float:
    """The next step after an accepted one with error norm ``en`` (the one-step methods)."""
    factor: float = min(FAC_MAX, max(FAC_MIN, SAFETY * max(en, ERR_FLOOR) ** exponent))
    return hs * factor


@jit
def _shrunk(hs: float, en: float, exponent: float) -> float:
    """The retry after a rejected step with error norm ``en`` (the one-step methods)."""
    factor: float = max(FAC_MIN, SAFETY * en**exponent)
    return hs * factor


@jit_inline
def _rk4_step(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    hs: float,
    ist: IntArray,
    f0: FloatArray,
    yt: FloatArray,
    k2: FloatArray,
    k3: FloatArray,
    k4: FloatArray,
    ynew: FloatArray,
    k7: FloatArray,
    aux_new: FloatArray,
) -> int:
    """One classical Runge-Kutta step of ``hs``: nodes 1/2, 1/2, 1 and weights (1, 2, 2, 1) / 6.
    Returns ACCEPTED, or FAILED where the end state or f there is not finite."""
    n = y.shape[0]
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
        return FAILED
    return ACCEPTED


@jit_inline
def _dopri_step(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    hs: float,
    cfg: IntegratorConfig,
    ist: IntArray,
    f0: FloatArray,
    k2: FloatArray,
    k3: FloatArray,
    k4: FloatArray,
    k5: FloatArray,
    k6: FloatArray,
    k7: FloatArray,
    yt: FloatArray,
    ynew: FloatArray,
    err: FloatArray,
    aux_new: FloatArray,
) -> tuple[int, float]:
    """One Dormand-Prince 5(4) step of ``hs`` (k2 .. k6 the stages, k7 f at the end: first
    same as last). Returns (ACCEPTED, the next step) or (REJECTED, the retry's step); an
    accepted step also feeds Hairer's stiffness count (ist[I_STIFF], ist[I_NONSTIFF])."""
    n = y.shape[0]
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
        ynew[i] = y[i] + hs * (DP_B1 * f0[i] + DP_B3 * k3[i] + DP_B4 * k4[i] + DP_B5 * k5[i] + DP_B6 * k6[i])
    rhs(model, t + hs, ynew, p, tab, k7, aux_new)
    ist[I_RHS] += 6
    for i in range(n):
        err[i] = hs * (
            DP_E1 * f0[i] + DP_E3 * k3[i] + DP_E4 * k4[i] + DP_E5 * k5[i] + DP_E6 * k6[i] + DP_E7 * k7[i]
        )
    en = _err_norm(err, y, ynew, cfg.rtol, cfg.atol)
    if not (math.isfinite(en) and _all_finite(k7)):
        en = ERR_FAILED
    if not en <= 1.0:
        return REJECTED, _shrunk(hs, en, DOPRI_ERR_EXPONENT)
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
    return ACCEPTED, _grown(hs, en, DOPRI_ERR_EXPONENT)


@jit_inline
def _ros_step(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    hs: float,
    cfg: IntegratorConfig,
    ist: IntArray,
    f0: FloatArray,
    k1: FloatArray,
    k2: FloatArray,
    k3: FloatArray,
    k4: FloatArray,
    k5: FloatArray,
    k7: FloatArray,
    yt: FloatArray,
    ynew: FloatArray,
    err: FloatArray,
    aux_new: FloatArray,
    ft: FloatArray,
    jac: FloatArray,
    wmat: FloatArray,
    piv: IntArray,
    state: IntArray,
) -> tuple[int, float]:
    """One step of ``hs`` of the Rosenbrock 2(3) pair of Shampine & Reichelt (1997):

        W = I - h d J;  k1 = W^-1 (F0 + h d T);  F1 = f(t + h/2, y + h k1 / 2);
        k2 = W^-1 (F1 - k1) + k1;  y_new = y + h k2;  F2 = f(t + h, y_new);
        k3 = W^-1 (F2 - e32 (k2 - F1) - 2 (k1 - F0) + h d T);
        error = h/6 (k1 - 2 k2 + k3)   (d = ROS_D, e32 = ROS_E32)

    (the method's k1, k2, k3 in k1, k4, k5; F1 in k2, F2 in k7). J and T are evaluated at
    (t, y) when asked for (state[S_NEED_JAC]) or ``jac_every`` steps old. Returns (ACCEPTED,
    the next step) or (REJECTED, the retry's step); a rejection asks for a fresh Jacobian if
    the one used was not.
    """
    n = y.shape[0]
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
        state[S_JAC_AT_POINT] = 0  # for the BDF's purpose: not at its point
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
        ist[I_JAC_AGE] += 1
        return ACCEPTED, _grown(hs, en, ROS_ERR_EXPONENT)
    # a stale Jacobian may be why: refresh it before the retry
    state[S_NEED_JAC] = 1 if ist[I_JAC_AGE] > 0 else 0
    return REJECTED, _shrunk(hs, en, ROS_ERR_EXPONENT)


@jit_inline
def _bdf_newton(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    hs: float,
    c: float,
    order: int,
    cfg: IntegratorConfig,
    ist: IntArray,
    fst: FloatArray,
    hist: FloatArray,
    k5: FloatArray,
    k6: FloatArray,
    k7: FloatArray,
    ynew: FloatArray,
    aux_new: FloatArray,
    wmat: FloatArray,
    piv: IntArray,
    scale: FloatArray,
    dcor: FloatArray,
) -> tuple[bool, int]:
    """The corrector of a BDF step of ``hs`` at ``order``, with W = I - c J factorised in
    wmat: from the predictor y_pred = sum_{j <= k} D_j, a simplified Newton iteration on
    d - c f(t + h, y_pred + d) + psi = 0, psi = sum_{1..k} gamma_j D_j / alpha_k. Leaves
    y_pred + d in ynew, d in dcor, and the convergence rate in fst[F_CRATE]; returns
    (converged, the iteration it converged in)."""
    rtol, atol = cfg.rtol, cfg.atol
    n = ynew.shape[0]
    newton_tol = max(10.0 * EPS / rtol, 0.03)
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
    converged = False
    it = 0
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
    return converged, it


@jit_inline
def _bdf_accept(
    hs: float,
    en: float,
    safety: float,
    order: int,
    ist: IntArray,
    hist: FloatArray,
    dcor: FloatArray,
    err: FloatArray,
    scale: FloatArray,
) -> float:
    """An accepted BDF step of ``hs`` at ``order`` with error norm ``en``: the differences
    moved to its end, and after ``order + 1`` steps of equal size the order k - 1, k or k + 1
    that allows the longest step chosen (into ist[I_ORDER]). Returns the next step."""
    n = dcor.shape[0]
    # D_{k+2} = d - D_{k+1}; D_{k+1} = d; D_i += D_{i+1}, i = k .. 0
    for i in range(n):
        hist[order + 2, i] = dcor[i] - hist[order + 1, i]
        hist[order + 1, i] = dcor[i]
    for j in range(order, -1, -1):
        for i in range(n):
            hist[j, i] += hist[j + 1, i]
    ist[I_EQUAL] += 1
    ist[I_JAC_AGE] += 1
    if ist[I_EQUAL] < order + 1:
        return hs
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
    ist[I_ORDER] = new_order
    hnew: float = hs * min(BDF_FAC_MAX, safety * best)
    return hnew


@jit_inline
def _bdf_step(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    hs: float,
    cfg: IntegratorConfig,
    ist: IntArray,
    fst: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    hist: FloatArray,
    k5: FloatArray,
    k6: FloatArray,
    k7: FloatArray,
    ynew: FloatArray,
    err: FloatArray,
    aux_new: FloatArray,
    jac: FloatArray,
    wmat: FloatArray,
    piv: IntArray,
    scale: FloatArray,
    dcor: FloatArray,
    r1: FloatArray,
    r2: FloatArray,
    r3: FloatArray,
    state: IntArray,
    lu_for: FloatArray,
) -> tuple[int, float]:
    """One step of ``hs`` of the NDF of order ist[I_ORDER] (see "Methods"), from the
    differences in ``hist`` (started afresh at order 1 when ist[I_HIST_OK] is clear,
    rescaled when ``hs`` is not the step they are spaced by): W = I - (h/alpha_k) J
    factorised again only when h/alpha_k has moved more than LU_REUSE, J evaluated when asked
    for or ``jac_every`` steps old, the corrector by :func:`_bdf_newton`.

    Returns (ACCEPTED, the next step: :func:`_bdf_accept`), (REJECTED, the retry's step) or
    (RETRY, hs): Newton failed on a Jacobian from another point, so the same step is tried
    again with one at (t, y). On return state[S_ORDER] is the order of this step; its end
    state is in ynew (f is not evaluated there).
    """
    n = y.shape[0]
    lu_c = lu_for[0]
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
    state[S_ORDER] = order
    c = hs / NDF_ALPHA[order]
    if state[S_NEED_JAC] != 0 or ist[I_JAC_AGE] >= cfg.jac_every:
        # refreshed when Newton stalls, and at least every jac_every steps: a Newton that
        # converges in one iteration on the carried rate never measures the rate again, so
        # a Jacobian could otherwise go stale unseen
        if state[S_F0_STALE] != 0:
            _refresh(model, p, tab, t, y, f0, aux, ist)
            state[S_F0_STALE] = 0
        _jacobian(model, p, tab, t, y, f0, jac, k7, aux_new, ist)
        state[S_NEED_JAC] = 0
        state[S_JAC_AT_POINT] = 1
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
        converged, it = _bdf_newton(
            model,
            p,
            tab,
            t,
            hs,
            c,
            order,
            cfg,
            ist,
            fst,
            hist,
            k5,
            k6,
            k7,
            ynew,
            aux_new,
            wmat,
            piv,
            scale,
            dcor,
        )
    if not converged:
        if state[S_JAC_AT_POINT] != 0:
            lu_for[0] = -1.0
            return REJECTED, hs * NEWTON_FAIL_FACTOR
        lu_for[0] = lu_c
        state[S_NEED_JAC] = 1  # retry the same step with a fresh Jacobian
        return RETRY, hs
    lu_for[0] = lu_c
    for i in range(n):
        err[i] = NDF_ERR[order] * dcor[i]
        scale[i] = cfg.atol + cfg.rtol * abs(ynew[i])
    en = _rms(err, scale)
    safety = SAFETY * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + it + 1)
    if not en <= 1.0:
        return REJECTED, hs * max(FAC_MIN, safety * en ** (-1.0 / (order + 1)))
    state[S_JAC_AT_POINT] = 0
    return ACCEPTED, _bdf_accept(hs, en, safety, order, ist, hist, dcor, err, scale)


@jit_inline
def _auto_choose(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    h: float,
    sub: int,
    cfg: IntegratorConfig,
    ist: IntArray,
    fst: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    state: IntArray,
) -> None:
    """METHOD_AUTO, after an accepted step by ``sub`` whose successor is ``h``: hand over, or
    not, as "Methods" says (an implicit span ends; a Dormand-Prince step below ``h_stiff``;
    stiffness detected and the implicit method's measured work the lower)."""
    if sub == METHOD_ROS or sub == METHOD_BDF:
        span = cfg.stiff_start if ist[I_SWITCHES] == 0 else fst[F_IMPL_SPAN]
        if t - fst[F_T_SWITCH] >= span:
            if state[S_F0_STALE] != 0:
                _refresh(model, p, tab, t, y, f0, aux, ist)
                state[S_F0_STALE] = 0
            _switch(ist, fst, METHOD_DOPRI, t)
    elif h < cfg.h_stiff:
        _switch(ist, fst, METHOD_BDF, t)
    elif ist[I_STIFF] >= STIFF_STEPS and t >= fst[F_RETRY_T]:
        span = t - fst[F_T_SWITCH]
        rate = (_work(ist) - fst[F_WORK_SWITCH]) / span if span > 0.0 else 0.0
        stale = t - fst[F_T_COST_IMPL] > COST_AGE
        if fst[F_COST_IMPL] < 0.0 or stale or fst[F_COST_IMPL] < rate:
            if fst[F_COST_IMPL] >= 0.0 and not stale:
                # the implicit method won again: stay on it longer this time
                fst[F_IMPL_SPAN] = min(2.0 * fst[F_IMPL_SPAN], IMPL_SPAN_MAX)
            _switch(ist, fst, METHOD_BDF, t)
        else:
            fst[F_IMPL_SPAN] = cfg.stiff_span
            fst[F_RETRY_T] = t + RETRY_SPAN
            ist[I_STIFF] = 0


@jit_inline
def _leave(
    model: int,
    p: FloatArray,
    tab: FloatArray,
    t: float,
    y: FloatArray,
    h: float,
    ist: IntArray,
    fst: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    state: IntArray,
) -> None:
    """Keep ``h`` as the next call's first step and leave f0, aux at f(t, y)."""
    fst[F_H] = h
    if state[S_F0_STALE] != 0:
        _refresh(model, p, tab, t, y, f0, aux, ist)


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

    Each step is attempted by the stepper of the current method until one is accepted, then
    written to the record grid, and the auto method may hand over.

    The records are taken apart here, once per call, and the steppers given the arrays they
    use: each array an inlined function is given is a variable of its own, whose reference
    count is raised and dropped per call (two atomic operations), and a NamedTuple given
    raises and drops every array in it. Given the NamedTuples, the steppers raised and
    dropped some 50 arrays per step, about 10 % of the CPU time of paper-case-1-k2000.
    """
    model, p, tab = prob.model, prob.p, prob.tab
    ist = run.ist
    fst = run.fst
    f0 = run.f0
    aux = run.aux
    hist = run.hist
    rec_t = rec.t
    rec_y = rec.y
    rec_aux = rec.aux
    method = cfg.method
    n = y.shape[0]
    ws = _workspace(n, aux.shape[0])
    k1 = ws.k1
    k2 = ws.k2
    k3 = ws.k3
    k4 = ws.k4
    k5 = ws.k5
    k6 = ws.k6
    k7 = ws.k7
    yt = ws.yt
    ynew = ws.ynew
    err = ws.err
    dtmp = ws.dtmp
    aux_new = ws.aux_new
    jac = ws.jac
    piv = ws.piv
    ft = ws.ft
    wmat = ws.wmat
    scale = ws.scale
    dcor = ws.dcor
    r1 = ws.r1
    r2 = ws.r2
    r3 = ws.r3
    state = ws.state
    lu_for = ws.lu_for
    if fst[F_HAVE_F0] == 0.0:
        _refresh(model, p, tab, t, y, f0, aux, ist)
        fst[F_HAVE_F0] = 1.0
        ist[I_HIST_OK] = 0  # p changed (or the run starts): the BDF history is void
        if not _all_finite(f0):
            return ST_NONFINITE, t
    if fst[F_IMPL_SPAN] <= 0.0:
        fst[F_IMPL_SPAN] = cfg.stiff_span
    h = fst[F_H]
    if method == METHOD_RK4:
        h = cfg.h0
    elif h <= 0.0:
        h = cfg.h0
    steps = 0
    while t < t_end:
        if steps >= cfg.max_steps:
            _leave(model, p, tab, t, y, h, ist, fst, f0, aux, state)
            return ST_MAX_STEPS, t
        sub = method
        if method == METHOD_AUTO:
            sub = int(ist[I_SUB])
        last = False
        hs = min(h, cfg.h_max)
        if t + hs >= t_end or t + LAST_STEP_STRETCH * hs >= t_end:
            hs = t_end - t
            last = True
        while True:
            # one attempt by the method ``sub``: the step after an accepted one (RK4 keeps
            # its fixed h), or the retry's after a rejected one
            if sub == METHOD_RK4:
                outcome = _rk4_step(model, p, tab, t, y, hs, ist, f0, yt, k2, k3, k4, ynew, k7, aux_new)
                h_next = h
            elif sub == METHOD_DOPRI:
                outcome, h_next = _dopri_step(
                    model, p, tab, t, y, hs, cfg, ist, f0, k2, k3, k4, k5, k6, k7, yt, ynew, err, aux_new
                )
            elif sub == METHOD_BDF:
                outcome, h_next = _bdf_step(
                    model, p, tab, t, y, hs, cfg, ist, fst, f0, aux, hist, k5, k6, k7, ynew, err, aux_new,
                    jac, wmat, piv, scale, dcor, r1, r2, r3, state, lu_for,
                )  # fmt: skip
            else:
                outcome, h_next = _ros_step(
                    model, p, tab, t, y, hs, cfg, ist, f0, k1, k2, k3, k4, k5, k7, yt, ynew, err, aux_new,
                    ft, jac, wmat, piv, state,
                )  # fmt: skip
            if outcome == ACCEPTED:
                h = min(h, h_next) if last else h_next
                break
            if outcome == FAILED:
                fst[F_H] = h
                return ST_NONFINITE, t
            if outcome == RETRY:
                continue
            ist[I_REJECTED] += 1
            hs = h_next
            last = False
            if hs < cfg.h_min or not math.isfinite(hs):
                _leave(model, p, tab, t, y, hs, ist, fst, f0, aux, state)
                return ST_UNDERFLOW, t
            if method == METHOD_AUTO and sub == METHOD_DOPRI and hs < cfg.h_stiff:
                sub = METHOD_BDF
                _switch(ist, fst, METHOD_BDF, t)
        steps += 1
        ist[I_STEPS] += 1
        t_new = t_end if last else t + hs
        if sub == METHOD_BDF:
            # f is not evaluated at the accepted point: aux comes from the last Newton
            # iterate, within the Newton tolerance (a fraction of the error tolerance) of it
            _record_bdf(
                model, p, tab, rec_t, rec_y, rec_aux, ist, t_new, hs, int(state[S_ORDER]), hist, yt, dtmp
            )
            state[S_F0_STALE] = 1
        else:
            _record(model, p, tab, rec_t, rec_y, rec_aux, ist, t, y, f0, t_new, ynew, k7, yt, dtmp)
            for i in range(n):
                f0[i] = k7[i]
        t = t_new
        for i in range(n):
            y[i] = ynew[i]
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        if method == METHOD_AUTO:
            _auto_choose(model, p, tab, t, y, h, sub, cfg, ist, fst, f0, aux, state)
        code = stop(model, t, y, aux, p)
        if code != 0:
            ist[I_EVENT] = code
            _leave(model, p, tab, t, y, h, ist, fst, f0, aux, state)
            return ST_EVENT, t
    _leave(model, p, tab, t, y, h, ist, fst, f0, aux, state)
    return ST_OK, t
