"""sim_core.jacobian against central finite differences of the right-hand side.

How the comparison works
------------------------
A central difference D(h) = (f(y + h e_j) - f(y - h e_j)) / 2h has truncation error
~ h^2 f'''/6 and rounding error ~ eps |f| / h. The right-hand side has very different
curvature scales per state (e_x, e_y live within a few cm of a funnel pole at t = 30 s, while x
itself is 15 m; u, v, r enter through |.|), so no single step relative to |y_j| suits every
column: a step of 6e-6 |x| gives 4 % errors in the x column at t = 30 s. Instead each column is
differenced on a ladder of steps h_k = H0 s_j RATIO^-k (s_j = max(|y_j|, 0.01)), and per entry
the three consecutive steps whose differences agree best are used: with
E = max(|D_k - D_k+1|, |D_k+1 - D_k+2|), both error terms of D_k+1 are bounded by ~E (its
truncation error is 1.1 |D_k+1 - D_k+2| at RATIO = 3.3; its rounding noise shows up in both
differences). RATIO is not a power of two: with steps in the ratio 2^n, the rounding of
f(y +- h) of a locally linear f repeats exactly from step to step, and three steps can agree
while all are off by the same rounding. The analytic entry J_ij must satisfy

    |J_ij - D_k+1| <= 3 E + RTOL |D_k+1| + ATOL R_i / s_j + 4 eps |f_i| / h_k+1

RTOL = 1e-8 covers the rounding of the analytic formula itself (well above eps because of
cancellations inside the law, far below any real mistake: a relative error of 1e-4 is caught in
every column, see test_comparison_catches_a_wrong_entry). ATOL is an absolute floor for entries
that are zero up to rounding: R_i = max_k |J_ik| s_k is row i's largest response to a
state-sized change of any state, and 1e-11 of it is below anything a Newton iteration could
notice. The last term is the resolution of f itself: in the stiff transient |f_i| reaches 1e11
(m33_hat'), and a change of f_i below eps |f_i| is rounded away at every step, so all the
differences agree on 0 and E says nothing; such entries are checked only as far as f resolves
them.

Kinks
-----
The right-hand side is non-smooth where |.| or max switches argument, where an angle wraps or
atan2 crosses its cut, where an actuator reaches its limit, at a funnel pole, where phi_1 of
(22) is 0 and where its largest singular value is repeated. :func:`_branch` names the branch
the function takes at a point (the signs of u, v, r and X_d_dot stand for phi_1 = 0); a step is
used for a column only if both of its stencil points are on the centre's branch, and a column
with fewer than three such consecutive steps is skipped (and counted: the real-run states must
have every column checked). A repeated singular value looks the same from both sides, so no
branch test sees it: points whose two largest singular values are within GAP_MIN = 0.1 % are
left out instead (none of the real-run states is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from sim_core import layout as L
from sim_core import ppc
from sim_core.closed_loop import closed_loop
from sim_core.compiled import compile_scenario
from sim_core.jacobian import _spectral_sensitivity, bounding_function_gradient, closed_loop_jacobian
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import RECORDED
from sim_core.simulate import Simulation

STATE_NAMES = L.STATE_NAMES
H0, RATIO, LEVELS = 1e-2, 3.3, 13  # steps from 1e-2 s_j down to 6e-9 s_j
RTOL, ATOL = 1e-8, 1e-11
EPS = np.finfo(float).eps

# --- finite differences on a ladder ----------------------------------------------------------


def fd_ladder(fun, x, scales):
    """Central differences of ``fun(x) -> (value, branch)`` on the step ladder.

    Returns D (LEVELS, m, n) and usable (LEVELS, n): whether both stencil points of step k in
    column j are on the branch of x.
    """
    f0, b0 = fun(x)
    n, m = len(x), len(f0)
    D = np.full((LEVELS, m, n), np.nan)
    usable = np.zeros((LEVELS, n), dtype=bool)
    for j in range(n):
        for k in range(LEVELS):
            h = H0 * scales[j] * RATIO**-k
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            fp, bp = fun(xp)
            fm, bm = fun(xm)
            D[k, :, j] = (fp - fm) / (xp[j] - xm[j])
            usable[k, j] = bp == b0 and bm == b0
    return D, usable


def best_differences(D, usable, scales):
    """Per entry, the middle difference of the best-agreeing usable triple, its E and its step.

    Returns (Dstar (m, n), E (m, n), H (m, n), checked (n,)); unchecked columns hold NaN. Ties
    go to the larger step (the smaller rounding floor, see :func:`compare`).
    """
    _, m, n = D.shape
    Dstar = np.full((m, n), np.nan)
    E = np.full((m, n), np.inf)
    H = np.full((m, n), np.nan)
    for j in range(n):
        for k in range(LEVELS - 2):
            if not usable[k : k + 3, j].all():
                continue
            ek = np.maximum(np.abs(D[k, :, j] - D[k + 1, :, j]), np.abs(D[k + 1, :, j] - D[k + 2, :, j]))
            better = ek < E[:, j]
            E[better, j] = ek[better]
            Dstar[better, j] = D[k + 1, better, j]
            H[better, j] = H0 * scales[j] * RATIO ** -(k + 1)
    checked = np.isfinite(E).all(axis=0)
    return Dstar, E, H, checked


def compare(J, f0, Dstar, E, H, checked, scales):
    """(bad, err, tol) of J against the differences, (m, n) each (module docstring)."""
    Dc = np.where(checked[None, :], Dstar, 0.0)
    row_scale = np.max(np.abs(Dc) * scales[None, :], axis=1)
    # f(y + h) and f(y - h) are rounded to ~eps |f|: a change below that is invisible
    resolution = 4.0 * EPS * np.abs(f0)[:, None] / H
    err = np.abs(J - Dstar)
    tol = 3.0 * E + RTOL * np.abs(Dstar) + ATOL * row_scale[:, None] / scales[None, :] + resolution
    bad = checked[None, :] & ~(err <= tol)
    return bad, np.where(checked[None, :], err, 0.0), np.where(checked[None, :], tol, np.inf)


def worst_resolved(err, tol, Dstar):
    """The worst |J - D| / |D| over the entries the differences resolve to 1e-6 or better."""
    with np.errstate(divide="ignore", invalid="ignore"):
        resolved = tol <= 1e-6 * np.abs(Dstar)
        rel = np.where(resolved, err / np.abs(Dstar), 0.0)
    return float(rel.max()), int(resolved.sum())


# --- the closed loop and its branches ------------------------------------------------------


def rhs(t, y, p, tab):
    dy, aux = np.empty(L.N_STATE), np.empty(L.N_AUX)
    closed_loop(t, y, p, tab, dy, aux)
    return dy, aux


def _wraps(a):
    """How many 2 pi ppc.wrap_angle removes from a."""
    return 0 if -math.pi < a <= math.pi else math.ceil((a - math.pi) / (2.0 * math.pi))


def _branch(t, y, p, tab, aux, dy):
    """The branch closed_loop takes at (t, y): every switch of a non-smooth function in it."""
    u, v, r = y[L.U], y[L.V], y[L.R]
    au, av, ar = abs(u), abs(v), abs(r)
    # numba's max keeps its first argument unless a later one is strictly larger
    inner = 2 if ar > av else 1
    top = inner if max(av, ar) > au else 0
    ex, ey, epsi = aux[L.A_E], aux[L.A_E + 1], aux[L.A_E + 2]
    psi_d, psi_alpha = aux[L.A_PSID], aux[L.A_PSI_ALPHA]
    ya, xa = (ey, ex) if int(p[L.P_APPROACH]) == L.APPROACH_LITERAL else (-ey, -ex)
    theta = math.atan2(ya, xa)
    b: list[Any] = [
        top,
        u >= 0.0,
        v >= 0.0,
        r >= 0.0,
        *(dy[L.XD] >= 0.0),  # with those of u, v, r: the signs of the entries of phi_1 (24)
        round((y[L.PSI] - psi_alpha - epsi) / (2.0 * math.pi)),  # e_psi wrapped
        (ya >= 0.0) if xa < 0.0 else None,  # atan2's cut
        _wraps(theta - psi_d),  # the gap of blend "wrap"
    ]
    for j in range(3):  # which side of each funnel pole
        e = aux[L.A_E + j]
        b += [e < aux[L.A_EBAR + j], e > -aux[L.A_ELOW + j]]
    for tau, lim in ((aux[L.A_TAU_U], p[L.P_TAU_U_MAX]), (aux[L.A_TAU_R], p[L.P_TAU_R_MAX])):
        b.append(lim > 0.0 and abs(tau) >= lim)
    if int(p[L.P_DIST_KIND]) in (L.DIST_CURRENT, L.DIST_GAUSS_MARKOV):
        # the |.| of the relative velocity in the damping
        nur = _relative_velocity(t, y, p, tab)
        b += [nur[0] >= 0.0, nur[1] >= 0.0]
    return tuple(b)


def phi1_gap(x):
    """(sigma_1 - sigma_2) / sigma_1 of phi_1 at x = (u, v, r, X_d_dot): the spectral norm has a
    kink where it is 0, and no branch test finds that from the two sides (the largest singular
    value of a symmetric crossing is the same on both); points with a gap below GAP_MIN are
    left out instead."""
    sv = np.linalg.svd(_phi1(x[0], x[1], x[2], x[3:]), compute_uv=False)
    return (sv[0] - sv[1]) / sv[0] if sv[0] > 0.0 else 0.0


GAP_MIN = 1e-3


def _closed_loop_gap(t, y, p, tab):
    dy, _ = rhs(t, y, p, tab)
    return phi1_gap(np.array([y[L.U], y[L.V], y[L.R], *dy[L.XD]]))


def _relative_velocity(t, y, p, tab):
    from sim_core.disturbance import gauss_markov_velocity

    if int(p[L.P_DIST_KIND]) == L.DIST_CURRENT:
        s, a = p[L.P_CURRENT_SPEED], p[L.P_CURRENT_DIRECTION]
        vcx, vcy = s * math.cos(a), s * math.sin(a)
    else:
        vcx, vcy = gauss_markov_velocity(t, tab, int(p[L.P_TAB_DIST]))
    c, s_ = math.cos(y[L.PSI]), math.sin(y[L.PSI])
    return y[L.U] - (c * vcx + s_ * vcy), y[L.V] - (-s_ * vcx + c * vcy)


def _phi1(u, v, r, xd_dot):
    return np.array([[xd_dot[0], -v * r, 0.0], [u * r, xd_dot[1], 0.0], [-u * v, u * v, xd_dot[2]]])


def state_scales(y):
    return np.maximum(np.abs(y), 0.01)


def check_jacobian(t, y, p, tab):
    """The analytic Jacobian at (t, y) and its comparison with the differences."""
    J = np.empty((L.N_STATE, L.N_STATE))
    closed_loop_jacobian(t, y, p, tab, J)

    def fun(yy):
        dy, aux = rhs(t, yy, p, tab)
        return dy, _branch(t, yy, p, tab, aux, dy)

    scales = state_scales(y)
    D, usable = fd_ladder(fun, y, scales)
    Dstar, E, H, checked = best_differences(D, usable, scales)
    f0 = fun(y)[0]
    bad, err, tol = compare(J, f0, Dstar, E, H, checked, scales)
    return Check(J, f0, Dstar, E, H, checked, scales, bad, err, tol)


@dataclass
class Check:
    J: np.ndarray
    f0: np.ndarray
    Dstar: np.ndarray
    E: np.ndarray
    H: np.ndarray
    checked: np.ndarray
    scales: np.ndarray
    bad: np.ndarray
    err: np.ndarray
    tol: np.ndarray

    def message(self, t):
        worst, n = worst_resolved(self.err, self.tol, self.Dstar)
        lines = [f"t = {t}: {int(self.bad.sum())} entries off; worst of {n} resolved entries {worst:.2g}"]
        for i, j in list(zip(*np.nonzero(self.bad)))[:20]:
            lines.append(
                f"d({STATE_NAMES[i]}')/d{STATE_NAMES[j]}: analytic {self.J[i, j]:.10g}, "
                f"FD {self.Dstar[i, j]:.10g} (tolerance {self.tol[i, j]:.2g})"
            )
        return "\n".join(lines)


# --- states from real runs -----------------------------------------------------------------


@cache
def run_states(preset: str, overrides: tuple[tuple[str, Any], ...], times: tuple[float, ...]):
    """[(t, y, p, tab)] of a real run at the given times (the run's end if it stops first)."""
    sc = load_preset(preset)
    if overrides:
        sc = with_overrides(sc, dict(overrides))
    sim = Simulation(sc)
    out = []
    for target in times:
        sim.advance(target - sim.t)
        out.append((sim.t, sim.y.copy(), sim.p.copy(), sim.tab))
    return out


def _case(preset, times, overrides=(), p_from=None):
    """A test case: states of ``preset`` (+ overrides) at ``times``; with ``p_from`` the
    states come from that preset's run instead (for options whose own run stops at t = 0)."""
    return pytest.param(preset, tuple(times), tuple(overrides), p_from, id=_case_id(preset, times, overrides))


def _case_id(preset, times, overrides):
    ov = ",".join(f"{k.split('.')[-1]}={v}" for k, v in overrides)
    return f"{preset}[{ov}]@{'/'.join(f'{t:g}' for t in times)}"


K2000 = "paper-case-1-k2000"
CASES = [
    _case(K2000, (0.001, 1.0, 30.0)),
    _case("paper-case-2-k2000", (1.0, 10.0)),  # paper-50, masses +10 %
    _case("paper-case-1-k2000-com", (0.001, 1.0, 30.0)),  # the comparison law (51)-(54)
    _case("demo-circle", (1.0, 20.0)),  # circle, Gauss-Markov current
    _case("demo-figure-eight", (1.0, 20.0)),
    _case("demo-sinusoid", (1.0, 20.0)),  # constant current
    _case(K2000, (1.0, 10.0), [("controller.options.norm", "fro")]),
    _case(K2000, (1.0, 10.0), [("controller.options.blend", "literal")]),
    _case(K2000, (1.0, 10.0), [("controller.options.wrap_error", False)]),
    _case(K2000, (1.0, 10.0), [("reference.heading", "los")]),
    _case(K2000, (1.0, 30.0), [("controller.options.approach", "literal")], p_from=K2000),
    _case(K2000, (0.5, 2.0), [("actuators.tau_u_max", 200.0), ("actuators.tau_r_max", 50.0)]),
    _case(K2000, (1.0, 10.0), [("disturbance.kind", "none")]),
    _case(K2000, (1.0, 10.0), [("disturbance.kind", "current")]),
    _case(K2000, (1.0, 10.0), [("disturbance.kind", "gauss-markov")]),
    _case(K2000, (1.0, 10.0), [("reference.kind", "figure-eight")]),
    _case(K2000, (1.0, 10.0), [("reference.kind", "line")]),
    _case(K2000, (1.0, 10.0), [("reference.kind", "waypoints")]),
    _case("paper-case-1-k2000-com", (1.0, 30.0), [("controller.options.norm", "fro")]),
]


def case_states(preset, times, overrides, p_from):
    if p_from is None:
        return run_states(preset, overrides, times)
    # the option's own start is outside the funnel, which the Scenario refuses: validated as
    # a record would be, for its parameters only
    sc = with_overrides(load_preset(preset), dict(overrides), context={RECORDED: True})
    p, tab = compile_scenario(sc)
    return [(t, y, p, tab) for t, y, _, _ in run_states(p_from, (), times)]


@pytest.mark.parametrize("preset,times,overrides,p_from", CASES)
def test_jacobian_matches_finite_differences_on_real_runs(preset, times, overrides, p_from):
    for t, y, p, tab in case_states(preset, times, overrides, p_from):
        assert int(p[L.P_NORM]) == L.NORM_FRO or _closed_loop_gap(t, y, p, tab) > GAP_MIN
        c = check_jacobian(t, y, p, tab)
        on_kink = [STATE_NAMES[j] for j in np.nonzero(~c.checked)[0]]
        assert not on_kink, f"t = {t}: columns on a kink: {on_kink}"
        assert not c.bad.any(), c.message(t)


def test_saturation_case_is_clipped():
    """The actuator-limit case above exercises the clipped side (else it would test nothing)."""
    states = run_states(K2000, (("actuators.tau_u_max", 200.0), ("actuators.tau_r_max", 50.0)), (0.5, 2.0))
    clipped = 0
    for t, y, p, tab in states:
        _, aux = rhs(t, y, p, tab)
        clipped += abs(aux[L.A_TAU_U]) >= 200.0
        clipped += abs(aux[L.A_TAU_R]) >= 50.0
    assert clipped >= 1


@pytest.mark.parametrize("preset", preset_names())
def test_jacobian_at_the_initial_state(preset):
    """t = 0 of every preset: finite everywhere, and the columns off a kink match.

    X_d(0) = alpha(0) (18) makes X_d_dot(0) = 0, and every preset starts with v = r = 0, so
    phi_1(0) = 0 (22): the norms of (24) have their kink there, and every state that moves
    phi_1 (x, y, psi through alpha; u, v, r; X_d) has a one-sided derivative at t = 0 (the
    analytic one takes the subgradient 0 of the norm at 0). The kink test skips those columns;
    lambda2, chi2, m_hat and Theta_hat must match."""
    t, y, p, tab = run_states(preset, (), (0.0,))[0]
    c = check_jacobian(t, y, p, tab)
    assert np.isfinite(c.J).all()
    skipped = {STATE_NAMES[j] for j in np.nonzero(~c.checked)[0]}
    assert skipped <= set(STATE_NAMES[: L.XD0 + 3])
    assert not c.bad.any(), c.message(t)


# --- (b) states near those of real runs, every branch of p -------------------------------

#: (preset, time) of the real-run states the generated states are drawn around
BASES = [(K2000, 0.001), (K2000, 1.0), (K2000, 30.0), ("paper-case-1-k2000-com", 30.0), ("demo-circle", 20.0)]
_BASE_TIMES = {
    K2000: (0.001, 1.0, 30.0),
    "paper-case-1-k2000-com": (0.001, 1.0, 30.0),
    "demo-circle": (1.0, 20.0),
}


def base_state(k):
    preset, t = BASES[k]
    times = _BASE_TIMES[preset]
    return run_states(preset, (), times)[times.index(t)]


@st.composite
def nearby_cases(draw):
    """A state near a real-run state, with every option, law, disturbance kind and actuator
    limit of p drawn independently (so combinations no preset has are covered too)."""
    t, y, p, tab = base_state(draw(st.integers(0, len(BASES) - 1)))
    y, p = y.copy(), p.copy()
    _, aux = rhs(t, y, p, tab)
    # positions and heading within a third of their funnel margin (poles stay away), the rest
    # within 5 % of their size
    margin = [min(aux[L.A_EBAR + j] - aux[L.A_E + j], aux[L.A_E + j] + aux[L.A_ELOW + j]) for j in range(3)]
    spread = 0.05 * state_scales(y)
    spread[L.X] = spread[L.Y] = min(margin[0], margin[1]) / 3.0
    spread[L.PSI] = margin[2] / 3.0
    y += np.array([draw(st.floats(-1.0, 1.0)) for _ in range(L.N_STATE)]) * spread
    p[L.P_LAW] = draw(st.sampled_from([L.LAW_PPC, L.LAW_COM]))
    p[L.P_APPROACH] = draw(st.sampled_from([L.APPROACH_TOWARD, L.APPROACH_LITERAL]))
    p[L.P_BLEND] = draw(st.sampled_from([L.BLEND_WRAP, L.BLEND_LITERAL]))
    p[L.P_NORM] = draw(st.sampled_from([L.NORM_SPECTRAL, L.NORM_FRO]))
    p[L.P_WRAP_ERR] = draw(st.sampled_from([0.0, 1.0]))
    p[L.P_HEADING] = draw(st.sampled_from([L.HEADING_TANGENT, L.HEADING_LOS]))
    kinds = [L.DIST_NONE, L.DIST_PAPER49, L.DIST_PAPER50, L.DIST_CURRENT]
    if p[L.P_TAB_DIST] >= 0:  # the Gauss-Markov samples are in this run's table
        kinds.append(L.DIST_GAUSS_MARKOV)
    p[L.P_DIST_KIND] = draw(st.sampled_from(kinds))
    if p[L.P_DIST_KIND] in (L.DIST_PAPER49, L.DIST_PAPER50):
        p[L.P_DIST_SCALE] = draw(st.floats(0.0, 10.0))
    elif p[L.P_DIST_KIND] == L.DIST_CURRENT:
        p[L.P_CURRENT_SPEED] = draw(st.floats(0.0, 3.0))
        p[L.P_CURRENT_DIRECTION] = draw(st.floats(-math.pi, math.pi))
    # actuator limits: none, or a limit the demand exceeds (clipped) or stays within
    p[L.P_TAU_U_MAX] = p[L.P_TAU_R_MAX] = 0.0
    _, aux = rhs(t, y, p, tab)
    for slot, tau in ((L.P_TAU_U_MAX, aux[L.A_TAU_U]), (L.P_TAU_R_MAX, aux[L.A_TAU_R])):
        p[slot] = draw(st.sampled_from([0.0, 0.5, 2.0])) * abs(tau)
    return t, y, p, tab


@given(case=nearby_cases())
def test_jacobian_matches_finite_differences_near_real_runs(case):
    t, y, p, tab = case
    assume(int(p[L.P_NORM]) == L.NORM_FRO or _closed_loop_gap(t, y, p, tab) > GAP_MIN)
    c = check_jacobian(t, y, p, tab)
    # a drawn state may sit next to a kink in a column or two, never in most of them
    assert c.checked.sum() >= 12, f"only {int(c.checked.sum())} columns off a kink"
    assert not c.bad.any(), c.message(t)


# --- the bounding function (24) on its own -----------------------------------------------


def _phi_branch(x, p):
    """The branch of ppc.bounding_function at x = (u, v, r, X_d_dot): which of |u|, |v|, |r|
    the max takes, and the signs."""
    a = np.abs(x[:3])
    inner = 2 if a[2] > a[1] else 1
    top = inner if max(a[1], a[2]) > a[0] else 0
    # the signs of u, v, r and X_d_dot fix those of every entry of phi_1: both norms have a
    # kink at phi_1 = 0 and the 2-norm of nu one at nu = 0, which a step can only reach by
    # moving one of them through 0
    return (top, *(x >= 0.0))


@pytest.mark.parametrize("norm", [L.NORM_SPECTRAL, L.NORM_FRO])
@given(
    nu=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    xd_dot=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
)
# the two smaller singular values equal (A = diag(3, 1, 1)): the closed form's acos has an
# infinite slope there, the largest singular value does not
@example(nu=(1.0, 0.0, 0.0), xd_dot=(3.0, 1.0, 1.0))
@example(nu=(0.5, -0.2, 0.1), xd_dot=(0.0, 0.0, 0.0))  # phi_1 from the velocities alone
def test_bounding_function_gradient_matches_finite_differences(norm, nu, xd_dot):
    p = np.zeros(L.N_PARAM)
    p[L.P_NORM] = norm
    x = np.array([*nu, *xd_dot])
    assume(norm == L.NORM_FRO or phi1_gap(x) > GAP_MIN)

    def fun(xx):
        return np.array([ppc.bounding_function(xx[:3], xx[3:], p)]), _phi_branch(xx, p)

    g = np.array([bounding_function_gradient(x[:3], x[3:], p)])
    scales = state_scales(x)
    D, usable = fd_ladder(fun, x, scales)
    Dstar, E, H, checked = best_differences(D, usable, scales)
    assume(checked.any())
    bad, _, tol = compare(g, fun(x)[0], Dstar, E, H, checked, scales)
    assert not bad.any(), f"analytic {g}, FD {Dstar}, tolerance {tol}"


@given(
    nu=st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    xd_dot=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
)
def test_spectral_sensitivity_matches_svd(nu, xd_dot):
    """d sigma_max / d m_ij = u_i v_j (the top singular pair; its joint sign does not matter).
    The singular vectors are conditioned as 1 / gap: the tolerance is 1e-13 / gap (unit
    vectors, so absolute)."""
    A = _phi1(nu[0], nu[1], nu[2], xd_dot)
    U_, sv, Vt = np.linalg.svd(A)
    assume(sv[0] > 0.0)
    gap = (sv[0] - sv[1]) / sv[0]
    assume(gap > 1e-6)
    ref = np.outer(U_[:, 0], Vt[0])
    entries = ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2))
    got = _spectral_sensitivity(*(A[i, j] for i, j in entries))
    err = max(abs(g - ref[i, j]) for g, (i, j) in zip(got, entries))
    assert err <= 1e-13 / gap


# --- the comparison can fail --------------------------------------------------------------


def _default_state_30s():
    return run_states(K2000, (), (0.001, 1.0, 30.0))[2]


def test_comparison_catches_a_wrong_entry():
    """In every column, the best-resolved entry made wrong by ten times its tolerance is
    flagged, and that is a relative error of at most 1e-4: a mistake that size in any column
    cannot pass."""
    t, y, p, tab = _default_state_30s()
    c = check_jacobian(t, y, p, tab)
    assert not c.bad.any(), c.message(t)
    for j in range(L.N_STATE):
        with np.errstate(divide="ignore", invalid="ignore"):
            rel_tol = np.where(np.abs(c.Dstar[:, j]) > 0.0, c.tol[:, j] / np.abs(c.Dstar[:, j]), np.inf)
        i = int(np.argmin(rel_tol))
        wrong = 10.0 * rel_tol[i]
        assert wrong <= 1e-4, f"column {STATE_NAMES[j]}: no entry resolved to 1e-5"
        J = c.J.copy()
        J[i, j] *= 1.0 + wrong
        bad, _, _ = compare(J, c.f0, c.Dstar, c.E, c.H, c.checked, c.scales)
        assert bad[i, j], f"d({STATE_NAMES[i]}')/d{STATE_NAMES[j]} * (1 + {wrong:.2g}) not caught"
        assert bad.sum() == 1


@pytest.mark.parametrize("row", [L.U, L.V])
def test_comparison_catches_a_forgotten_term(row):
    """Forgetting that d = J^T(psi) f(t) of (49) turns with psi is caught, in u' (where it is
    1e-5 of the entry) and in v'."""
    t, y, p, tab = _default_state_30s()
    c = check_jacobian(t, y, p, tab)
    _, aux = rhs(t, y, p, tab)
    d0, d1 = aux[L.A_D], aux[L.A_D + 1]
    J = c.J.copy()
    if row == L.U:
        J[L.U, L.PSI] -= d1 / p[L.P_M11]  # d d_1 / d psi = d_2
    else:
        J[L.V, L.PSI] -= -d0 / p[L.P_M22]  # d d_2 / d psi = -d_1
    bad, _, _ = compare(J, c.f0, c.Dstar, c.E, c.H, c.checked, c.scales)
    assert bad[row, L.PSI] and bad.sum() == 1
