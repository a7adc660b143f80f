"""The compile step: a validated Scenario -> the flat arrays of the compiled right-hand side.

:func:`compile_scenario` fills the parameter vector ``p`` and the auxiliary table ``tab``
whose layout :mod:`sim_core.layout` documents; :func:`write_gains` rewrites the gains alone
(live gain changes); :func:`method_code` gives the integrator's method code and
:func:`integrator_config` the integrator's configuration record.
"""

from __future__ import annotations

import math

import numpy as np

from sim_core import integrators as I
from sim_core import layout as L
from sim_core._types import FloatArray
from sim_core.disturbance import gauss_markov_table
from sim_core.scenario import (
    REF_KINDS,
    CurrentDisturbance,
    Gains,
    GaussMarkovDisturbance,
    Integrator,
    Paper49Disturbance,
    Paper50Disturbance,
    Scenario,
)

_METHODS = {
    "rk4": I.METHOD_RK4,
    "dopri": I.METHOD_DOPRI,
    "rosenbrock": I.METHOD_ROS,
    "bdf": I.METHOD_BDF,
    "auto": I.METHOD_AUTO,
}
#: the reference's codes: Scenario.start_parameters writes the reference's slots
_REF_KINDS = REF_KINDS
_DIST_KINDS = {
    "none": L.DIST_NONE,
    "paper-49": L.DIST_PAPER49,
    "paper-50": L.DIST_PAPER50,
    "current": L.DIST_CURRENT,
    "gauss-markov": L.DIST_GAUSS_MARKOV,
}


def method_code(sc: Scenario) -> int:
    """The integrator's METHOD_* code for the scenario's ``integrator.method``."""
    return _METHODS[sc.integrator.method]


def integrator_config(ig: Integrator, method: int, max_steps: int) -> I.IntegratorConfig:
    """The integrator's configuration record for ``ig``, with ``method`` (a METHOD_* code,
    which a run may change between chunks) and the step budget of one call.

    Every field gets the type the record declares, so numba compiles ``advance`` once.
    """
    return I.IntegratorConfig(
        method=int(method),
        rtol=float(ig.rtol),
        atol=float(ig.atol),
        h0=float(ig.h0),
        h_min=float(ig.h_min),
        h_max=float(ig.h_max),
        stiff_start=float(ig.stiff_start),
        stiff_span=float(ig.stiff_span),
        h_stiff=float(ig.h_stiff),
        jac_every=int(ig.jac_every),
        max_steps=int(max_steps),
    )


def write_gains(p: FloatArray, g: Gains) -> None:
    """Write the gains into a parameter vector (also used for live gain changes)."""
    p[L.P_K1 : L.P_K1 + 3] = g.K1  # K1,j at P_K1 + j
    p[L.P_K2] = g.K2
    p[L.P_K3_11], p[L.P_K3_12], p[L.P_K3_22], p[L.P_K3_23], p[L.P_K3_33] = g.K3
    p[L.P_GAMMA] = g.gamma
    p[L.P_GAMMA_CHI] = g.gamma_chi
    p[L.P_GAMMA_THETA] = g.Gamma
    p[L.P_SIGMA] = g.sigma
    p[L.P_H : L.P_H + 3] = g.H
    p[L.P_OMEGA : L.P_OMEGA + 3] = g.Omega
    p[L.P_TD] = g.T_d
    p[L.P_DELTA] = g.delta


def compile_scenario(sc: Scenario) -> tuple[FloatArray, FloatArray]:
    """(p, tab): the parameter vector and auxiliary table of the compiled model.

    The slots the error at t = 0 reads (the reference, the heading, the law's options, the
    funnel) are the Scenario's own :meth:`~sim_core.scenario.Scenario.start_parameters`;
    this writes the rest: the vehicle, the gains, the law, the limits, the stops, the
    disturbance (and its table, after the reference's).
    """
    p, tables = sc.start_parameters()
    v = sc.vehicle
    p[L.P_M11], p[L.P_M22], p[L.P_M33] = (
        v.m11 * v.mass_scale[0],
        v.m22 * v.mass_scale[1],
        v.m33 * v.mass_scale[2],
    )
    p[L.P_XU], p[L.P_XUU] = v.d11_linear, v.d11_quadratic
    p[L.P_YV], p[L.P_YVV] = v.d22_linear, v.d22_quadratic
    p[L.P_NR], p[L.P_NRR] = v.d33_linear, v.d33_quadratic
    write_gains(p, sc.controller.gains)
    p[L.P_LAW] = L.LAW_COM if sc.controller.law == "com" else L.LAW_PPC
    p[L.P_NORM] = L.NORM_FRO if sc.controller.options.norm == "fro" else L.NORM_SPECTRAL
    p[L.P_TAU_U_MAX] = sc.actuators.tau_u_max or 0.0
    p[L.P_TAU_R_MAX] = sc.actuators.tau_r_max or 0.0
    p[L.P_STOP_FUNNEL] = 1.0 if (sc.stop.funnel_exit and sc.controller.law == "ppc") else 0.0
    p[L.P_STOP_SWAY] = 1.0 if sc.stop.sway_mismatch else 0.0
    d = sc.disturbance
    p[L.P_TAB_DIST] = -1.0
    p[L.P_DIST_KIND] = _DIST_KINDS[d.kind]
    if isinstance(d, (Paper49Disturbance, Paper50Disturbance)):
        p[L.P_DIST_SCALE] = d.scale
    elif isinstance(d, CurrentDisturbance):
        p[L.P_CURRENT_SPEED], p[L.P_CURRENT_DIRECTION] = d.speed, d.direction
    elif isinstance(d, GaussMarkovDisturbance):
        mean = (d.mean_speed * math.cos(d.mean_direction), d.mean_speed * math.sin(d.mean_direction))
        p[L.P_TAB_DIST] = sum(len(t) for t in tables)
        tables.append(gauss_markov_table(sc.duration, mean, d.sigma, d.time_constant, d.seed))
    tab = np.concatenate(tables) if tables else np.zeros(1)
    return p, tab
