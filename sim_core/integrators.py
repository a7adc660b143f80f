"""Compiled ODE integrators over the models of :mod:`sim_core.models`.

The integrator knows nothing of vehicles or controllers: it calls the model
``f(t, y, p, tab, dy, aux)``, its stop test and its Jacobian by model code through
:mod:`sim_core.models`, so that every function here is cached on disk. It advances
the state from ``t`` to ``t_end`` (one chunk), writes states on a fixed record grid by cubic
Hermite interpolation between accepted steps (so the output does not depend on the internal
steps), and calls the model's ``check(t, y, aux, p) -> int`` after every accepted step so the
model can stop the run (funnel exit, ...). Everything it carries between chunks lives in the
``ist`` (int64) and ``fst`` (float64) arrays, so a run can be paused, re-parameterised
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
``sim_core.compiled.integrator_config`` builds it from a Scenario.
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

    method: int  # METHOD_RK4 | METHOD_DOPRI | METHOD_ROS | METHOD_AUTO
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


def start_arrays(
    method: int, h0: float, n: int, n_aux: int
) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """(ist, fst, f0, aux, hist) of a run that has not started: nothing measured yet, the
    first step ``h0``, and ``auto`` on Rosenbrock for its start. f0 and aux are zero and
    ``fst[F_HAVE_F0]`` clear: :func:`advance` evaluates f(t, y) first unless the caller sets
    them and the flag."""
    ist = np.zeros(N_IST, dtype=np.int64)
    fst = np.zeros(N_FST)
    ist[I_SUB] = METHOD_ROS if method == METHOD_AUTO else method
    fst[F_H] = h0
    fst[F_COST_IMPL] = fst[F_COST_DOPRI] = -1.0  # not measured yet
    return ist, fst, np.zeros(n), np.zeros(n_aux), np.zeros((N_HIST, n))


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
    t0: float,
    y0: FloatArray,
    f0: FloatArray,
    t1: float,
    y1: FloatArray,
    f1: FloatArray,
    p: FloatArray,
    tab: FloatArray,
    rec_t: FloatArray,
    rec_y: FloatArray,
    rec_aux: FloatArray,
    ist: IntArray,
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
    t1: float,
    h: float,
    order: int,
    hist: FloatArray,
    p: FloatArray,
    tab: FloatArray,
    rec_t: FloatArray,
    rec_y: FloatArray,
    rec_aux: FloatArray,
    ist: IntArray,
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
    t: float,
    y: FloatArray,
    fy: FloatArray,
    p: FloatArray,
    tab: FloatArray,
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
    t: float,
    y: FloatArray,
    p: FloatArray,
    tab: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    ist: IntArray,
) -> None:
    """f0, aux = f(t, y): after BDF steps, which leave them at the last Newton iterate."""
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


@jit
def advance(
    model: int,
    t: float,
    t_end: float,
    y: FloatArray,
    p: FloatArray,
    tab: FloatArray,
    cfg: IntegratorConfig,
    rec_t: FloatArray,
    rec_y: FloatArray,
    rec_aux: FloatArray,
    ist: IntArray,
    fst: FloatArray,
    f0: FloatArray,
    aux: FloatArray,
    hist: FloatArray,
) -> tuple[int, float]:
    """Advance ``y`` (in place) from t to t_end as ``cfg`` (:class:`IntegratorConfig`) says.
    Returns (status, t_reached).

    ``model`` is a MODEL_* code of :mod:`sim_core.models`; ``f0``/``aux`` hold f(t, y) and its
    aux outputs when ``fst[F_HAVE_F0]`` is set (carried between chunks; clearing it, as a
    change of ``p`` must, also restarts the BDF history); ``hist`` (``N_HIST`` x n) carries
    the BDF's differences; record rows are written from ``ist[I_REC]`` on.
    """
    method, rtol, atol = cfg.method, cfg.rtol, cfg.atol
    h0, h_min, h_max = cfg.h0, cfg.h_min, cfg.h_max
    stiff_start, stiff_span, h_stiff = cfg.stiff_start, cfg.stiff_span, cfg.h_stiff
    jac_every, max_steps = cfg.jac_every, cfg.max_steps
    n = y.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    k5 = np.empty(n)
    k6 = np.empty(n)
    k7 = np.empty(n)
    yt = np.empty(n)
    ynew = np.empty(n)
    err = np.empty(n)
    dtmp = np.empty(n)
    aux_new = np.empty(aux.shape[0])
    jac = np.empty((n, n))
    piv = np.empty(n, dtype=np.int64)
    ft = np.empty(n)
    wmat = np.empty((n, n))
    scale = np.empty(n)
    dcor = np.empty(n)  # BDF: the corrector's total change y_new - y_pred
    r1 = np.empty((N_HIST, N_HIST))
    r2 = np.empty((N_HIST, N_HIST))
    r3 = np.empty((N_HIST, N_HIST))
    need_jac = True  # no Jacobian is carried between chunks
    jac_current = False  # BDF: the Jacobian was evaluated at the current (t, y)
    lu_c = -1.0  # BDF: the h/alpha_k that W = I - (h/alpha_k) J is factorised for
    f0_stale = False  # BDF steps do not evaluate f at the accepted point
    newton_tol = max(10.0 * EPS / rtol, 0.03)
    order = 1  # BDF: the order of the step being taken
    it = 0  # BDF: the Newton iteration that converged
    if fst[F_HAVE_F0] == 0.0:
        rhs(model, t, y, p, tab, f0, aux)
        ist[I_RHS] += 1
        fst[F_HAVE_F0] = 1.0
        ist[I_HIST_OK] = 0  # p changed (or the run starts): the BDF history is void
        if not _all_finite(f0):
            return ST_NONFINITE, t
    if fst[F_IMPL_SPAN] <= 0.0:
        fst[F_IMPL_SPAN] = stiff_span
    h = fst[F_H]
    if method == METHOD_RK4:
        h = h0
    elif h <= 0.0:
        h = h0
    steps = 0
    while t < t_end:
        if steps >= max_steps:
            fst[F_H] = h
            if f0_stale:
                _refresh(model, t, y, p, tab, f0, aux, ist)
            return ST_MAX_STEPS, t
        sub = method
        if method == METHOD_AUTO:
            sub = int(ist[I_SUB])
        last = False
        hs = min(h, h_max)
        if t + hs >= t_end or t + LAST_STEP_STRETCH * hs >= t_end:
            hs = t_end - t
            last = True
        accepted = False
        while not accepted:
            if sub == METHOD_RK4:
                # the classical tableau: nodes 1/2, 1/2, 1 and weights (1, 2, 2, 1) / 6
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
                    fst[F_H] = h
                    return ST_NONFINITE, t
                accepted = True
            elif sub == METHOD_DOPRI:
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
                en = _err_norm(err, y, ynew, rtol, atol)
                if not (math.isfinite(en) and _all_finite(k7)):
                    en = ERR_FAILED
                if en <= 1.0:
                    accepted = True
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
                    hnew = hs * min(FAC_MAX, max(FAC_MIN, SAFETY * max(en, ERR_FLOOR) ** DOPRI_ERR_EXPONENT))
                    h = min(h, hnew) if last else hnew
                else:
                    ist[I_REJECTED] += 1
                    hs = hs * max(FAC_MIN, SAFETY * en**DOPRI_ERR_EXPONENT)
                    last = False
            elif sub == METHOD_BDF:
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
                if need_jac or ist[I_JAC_AGE] >= jac_every:
                    # refreshed when Newton stalls, and at least every jac_every steps: a
                    # Newton that converges in one iteration on the carried rate never
                    # measures the rate again, so a Jacobian could otherwise go stale unseen
                    if f0_stale:
                        _refresh(model, t, y, p, tab, f0, aux, ist)
                        f0_stale = False
                    _jacobian(model, t, y, f0, p, tab, jac, k7, aux_new, ist)
                    need_jac = False
                    jac_current = True
                    ist[I_JAC_AGE] = 0
                    lu_c = -1.0
                    fst[F_CRATE] = CRATE_NEW_JAC
                en = ERR_FAILED
                converged = False
                if lu_c <= 0.0 or abs(c / lu_c - 1.0) > LU_REUSE:
                    for i in range(n):
                        for j in range(n):
                            wmat[i, j] = -c * jac[i, j]
                        wmat[i, i] += 1.0
                    ist[I_LU] += 1
                    lu_c = c if _lu_factor(wmat, piv) else -1.0
                # W may be factorised for an h/alpha_k within LU_REUSE of c: the iteration
                # below uses c itself, so it converges to the same corrector, a little slower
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
                    # simplified Newton on d - c f(t + h, y_pred + d) + psi = 0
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
                if not converged:
                    if jac_current:
                        hs = hs * NEWTON_FAIL_FACTOR
                        lu_c = -1.0
                        ist[I_REJECTED] += 1
                        last = False
                    else:
                        need_jac = True  # retry the same step with a fresh Jacobian
                        continue
                else:
                    for i in range(n):
                        err[i] = NDF_ERR[order] * dcor[i]
                        scale[i] = atol + rtol * abs(ynew[i])
                    en = _rms(err, scale)
                    safety = SAFETY * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + it + 1)
                    if en <= 1.0:
                        accepted = True
                        # D_{k+2} = d - D_{k+1}; D_{k+1} = d; D_i += D_{i+1}, i = k .. 0
                        for i in range(n):
                            hist[order + 2, i] = dcor[i] - hist[order + 1, i]
                            hist[order + 1, i] = dcor[i]
                        for j in range(order, -1, -1):
                            for i in range(n):
                                hist[j, i] += hist[j + 1, i]
                        ist[I_EQUAL] += 1
                        ist[I_JAC_AGE] += 1
                        jac_current = False
                        hnew = hs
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
                            hnew = hs * min(BDF_FAC_MAX, safety * best)
                            ist[I_ORDER] = new_order
                        h = min(h, hnew) if last else hnew
                    else:
                        ist[I_REJECTED] += 1
                        hs = hs * max(FAC_MIN, safety * en ** (-1.0 / (order + 1)))
                        last = False
            else:  # Rosenbrock 2(3), Shampine & Reichelt (1997)
                # W = I - h d J;  k1 = W^-1 (F0 + h d T);  F1 = f(t + h/2, y + h k1 / 2);
                # k2 = W^-1 (F1 - k1) + k1;  y_new = y + h k2;  F2 = f(t + h, y_new);
                # k3 = W^-1 (F2 - e32 (k2 - F1) - 2 (k1 - F0) + h d T);
                # error = h/6 (k1 - 2 k2 + k3)   (d = ROS_D, e32 = ROS_E32)
                if need_jac or ist[I_JAC_AGE] >= jac_every:
                    # the Jacobian at (t, y), and the time derivative T by a forward difference
                    _jacobian(model, t, y, f0, p, tab, jac, k7, aux_new, ist)
                    dtt = FD_REL * max(abs(t), FD_T_FLOOR)
                    rhs(model, t + dtt, y, p, tab, k7, aux_new)
                    for i in range(n):
                        ft[i] = (k7[i] - f0[i]) / dtt
                    ist[I_RHS] += 1
                    ist[I_JAC_AGE] = 0
                    need_jac = False
                    jac_current = False  # for the BDF's purpose: not at its point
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
                    en = _err_norm(err, y, ynew, rtol, atol)
                    if not (math.isfinite(en) and _all_finite(k7) and _all_finite(ynew)):
                        en = ERR_FAILED
                if en <= 1.0:
                    accepted = True
                    ist[I_JAC_AGE] += 1
                    hnew = hs * min(FAC_MAX, max(FAC_MIN, SAFETY * max(en, ERR_FLOOR) ** ROS_ERR_EXPONENT))
                    h = min(h, hnew) if last else hnew
                else:
                    ist[I_REJECTED] += 1
                    hs = hs * max(FAC_MIN, SAFETY * en**ROS_ERR_EXPONENT)
                    last = False
                    # a stale Jacobian may be why: refresh it before the retry
                    need_jac = ist[I_JAC_AGE] > 0
            if not accepted:
                if hs < h_min or not math.isfinite(hs):
                    fst[F_H] = hs
                    if f0_stale:
                        _refresh(model, t, y, p, tab, f0, aux, ist)
                    return ST_UNDERFLOW, t
                if method == METHOD_AUTO and sub == METHOD_DOPRI and hs < h_stiff:
                    sub = METHOD_BDF
                    _switch(ist, fst, METHOD_BDF, t)
        steps += 1
        ist[I_STEPS] += 1
        t_new = t_end if last else t + hs
        if sub == METHOD_BDF:
            # f is not evaluated at the accepted point: aux comes from the last Newton
            # iterate, within the Newton tolerance (a fraction of the error tolerance) of it
            _record_bdf(model, t_new, hs, order, hist, p, tab, rec_t, rec_y, rec_aux, ist, yt, dtmp)
            f0_stale = True
        else:
            _record(model, t, y, f0, t_new, ynew, k7, p, tab, rec_t, rec_y, rec_aux, ist, yt, dtmp)
            for i in range(n):
                f0[i] = k7[i]
        t = t_new
        for i in range(n):
            y[i] = ynew[i]
        for i in range(aux.shape[0]):
            aux[i] = aux_new[i]
        if method == METHOD_AUTO:
            if sub == METHOD_ROS or sub == METHOD_BDF:
                span = stiff_start if ist[I_SWITCHES] == 0 else fst[F_IMPL_SPAN]
                if t - fst[F_T_SWITCH] >= span:
                    if f0_stale:
                        _refresh(model, t, y, p, tab, f0, aux, ist)
                        f0_stale = False
                    _switch(ist, fst, METHOD_DOPRI, t)
            elif h < h_stiff:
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
                    fst[F_IMPL_SPAN] = stiff_span
                    fst[F_RETRY_T] = t + RETRY_SPAN
                    ist[I_STIFF] = 0
        code = stop(model, t, y, aux, p)
        if code != 0:
            ist[I_EVENT] = code
            fst[F_H] = h
            if f0_stale:
                _refresh(model, t, y, p, tab, f0, aux, ist)
            return ST_EVENT, t
    fst[F_H] = h
    if f0_stale:
        _refresh(model, t, y, p, tab, f0, aux, ist)
    return ST_OK, t
