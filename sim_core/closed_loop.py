"""The closed loop: reference, controller, actuators, disturbance and vehicle in one RHS.

Every model function in this project has the signature ``(t, y, p, tab, ...)``: time (s),
closed-loop state (:mod:`sim_core.layout`), parameter vector, auxiliary table.
"""

from __future__ import annotations

import math

from sim_core import com, ppc
from sim_core._jit import jit
from sim_core._types import FloatArray
from sim_core.disturbance import body_disturbance
from sim_core.kinematics import earth_from_body
from sim_core.layout import (
    A_D,
    A_E,
    A_EBAR,
    A_ELOW,
    A_N2,
    A_PSI_ALPHA,
    A_PSID,
    A_TAU_R,
    A_TAU_U,
    A_XD,
    A_XD2_MISMATCH,
    A_YD,
    LAW_COM,
    P_K2,
    P_LAW,
    P_STOP_FUNNEL,
    P_STOP_SWAY,
    P_TAU_R_MAX,
    P_TAU_U_MAX,
    PSI,
    XD0,
    R,
    U,
    V,
    X,
    Y,
)
from sim_core.reference import desired_heading, position_reference
from sim_core.vehicle import body_acceleration


@jit
def saturate(x: float, limit: float) -> float:
    """Clip x to [-limit, limit]; a limit <= 0 means no actuator limit."""
    if limit <= 0.0:
        return x
    return min(limit, max(-limit, x))


@jit
def closed_loop(
    t: float, y: FloatArray, p: FloatArray, tab: FloatArray, dy: FloatArray, aux: FloatArray
) -> None:
    """Write dy/dt into ``dy`` and the recorded auxiliary outputs into ``aux``."""
    xd, yd, dxd, dyd, ddxd, ddyd = position_reference(t, p, tab)
    psi_d, psi_d_dot = desired_heading(xd, yd, dxd, dyd, ddxd, ddyd, p)
    if int(p[P_LAW]) == LAW_COM:
        tau_u, tau_r, e, psi_alpha, ebar, elow, n2 = com.control(
            t, y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p, dy
        )
    else:
        tau_u, tau_r, e, psi_alpha, ebar, elow, n2 = ppc.control(
            t, y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p, dy
        )
    tau_u = saturate(tau_u, p[P_TAU_U_MAX])
    tau_r = saturate(tau_r, p[P_TAU_R_MAX])
    psi = y[PSI]
    nu = (y[U], y[V], y[R])
    d = body_disturbance(t, psi, nu, p, tab)
    # (1): eta_dot = J(psi) nu
    dy[X], dy[Y], dy[PSI] = earth_from_body(psi, y[U], y[V], y[R])
    # (2)
    body_acceleration(nu, tau_u, tau_r, d, p, dy)
    aux[A_XD] = xd
    aux[A_YD] = yd
    aux[A_PSID] = psi_d
    aux[A_PSI_ALPHA] = psi_alpha
    for j in range(3):
        aux[A_E + j] = e[j]
        aux[A_EBAR + j] = ebar[j]
        aux[A_ELOW + j] = elow[j]
        aux[A_D + j] = d[j]
    aux[A_TAU_U] = tau_u
    aux[A_TAU_R] = tau_r
    aux[A_N2] = n2
    aux[A_XD2_MISMATCH] = y[XD0 + 1] - y[V]


# event codes of `check`
EV_NONE = 0
EV_FUNNEL = 1  # + axis (1, 2, 3): e_j reached a funnel bound
EV_SWAY = 4  # |X_d2 - v| >= K2: the additional control can no longer zero zbar2_2
EV_NONFINITE = 5


@jit
def check(t: float, y: FloatArray, aux: FloatArray, p: FloatArray) -> int:
    """Model checks after an accepted step; 0 means carry on (see the EV_* codes)."""
    for i in range(y.shape[0]):
        if not math.isfinite(y[i]):
            return EV_NONFINITE
    if p[P_STOP_FUNNEL] != 0.0:
        for j in range(3):
            e = aux[A_E + j]
            if e >= aux[A_EBAR + j] or e <= -aux[A_ELOW + j]:
                return EV_FUNNEL + j
    if p[P_STOP_SWAY] != 0.0 and abs(aux[A_XD2_MISMATCH]) >= p[P_K2]:
        return EV_SWAY
    return EV_NONE
