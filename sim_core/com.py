"""The comparison law tau_com of Section 4.2, eqs. (51)-(54): no prescribed performance.

    alpha_com = J^T(psi) (-K1 e + eta_alpha_dot)                                   (52)
    tau_com   = M_hat_com L2 [-J^T(psi) e - K3 zbar2 - Theta_hat phi^2 zbar2]       (51)

with the adaptive laws (53)-(54), which have the form of (33)-(34). The paper does not say how
the sway is handled; as NOTES item 9 decides, the same additional control (25)-(30) is used
with e in place of P z1. It shares Step 2 with the PPC law (:func:`sim_core.ppc.step2`).
"""

from __future__ import annotations

from sim_core import funnel, ppc
from sim_core._jit import jit
from sim_core._types import FloatArray, Vec3, Vec3Like
from sim_core.kinematics import body_from_earth
from sim_core.layout import P_K1, PSI, XD0


@jit
def intermediate_control(psi: float, e: Vec3Like, eta_alpha_dot: Vec3Like, p: FloatArray) -> Vec3:
    """alpha_com = J^T(psi) (-K1 e + eta_alpha_dot), eq. (52); K1 diagonal."""
    return body_from_earth(
        psi,
        -p[P_K1] * e[0] + eta_alpha_dot[0],
        -p[P_K1 + 1] * e[1] + eta_alpha_dot[1],
        -p[P_K1 + 2] * e[2] + eta_alpha_dot[2],
    )


@jit
def control(
    t: float,
    y: FloatArray,
    xd: float,
    yd: float,
    dxd: float,
    dyd: float,
    psi_d: float,
    psi_d_dot: float,
    p: FloatArray,
    dy: FloatArray,
) -> ppc.ControlOutput:
    """The comparison law; same returns as :func:`sim_core.ppc.control` (funnel for display)."""
    e, eta_alpha_dot, psi_alpha = ppc.tracking_error(y, xd, yd, dxd, dyd, psi_d, psi_d_dot, p)
    ebar, elow = funnel.all_bounds(t, p)
    alpha = intermediate_control(y[PSI], e, eta_alpha_dot, p)
    xd_dot = ppc.filter_rate(alpha, y, p)
    dy[XD0], dy[XD0 + 1], dy[XD0 + 2] = xd_dot
    feedback = body_from_earth(y[PSI], e[0], e[1], e[2])
    tau_u, tau_r, n2 = ppc.step2(y, xd_dot, feedback, p, dy)
    return tau_u, tau_r, e, psi_alpha, ebar, elow, n2
