"""Named slots of the closed-loop state vector, the parameter vector and the output row.

The compiled right-hand side works on flat float64 arrays; every index into them is one of
the constants below, never a bare number. A block of three (X_d, m_hat, K1, H, Omega, the
funnel axes, e, ebar, elow, d) is addressed as ``BLOCK + j``, j = 0, 1, 2 standing for the
paper's subscripts 1, 2, 3 (its notation section: a_j is the jth element of a, b_j the jth
diagonal entry of a diagonal b). The derivative ``dy`` is indexed like ``y``.

Closed-loop state ``y`` (length ``N_STATE``):

====== ============== ============================================== ========
index  symbol         meaning                                        unit
====== ============== ============================================== ========
0      x              north position, earth frame                    m
1      y              east position, earth frame                     m
2      psi            yaw angle (continuous, not wrapped)            rad
3      u              surge velocity, body frame                     m/s
4      v              sway velocity, body frame                      m/s
5      r              yaw rate                                       rad/s
6..8   X_d            DSC filter state, eq. (18)                     m/s, rad/s
9      lambda2        auxiliary state of the additional control (26) 1
10     chi2           Nussbaum argument, eq. (30)                    1
11..13 m_hat          inertia estimates m11, m22, m33, eq. (33)      kg, kg m^2
14     theta_hat      virtual-parameter estimate, eq. (34)           1
====== ============== ============================================== ========
"""

# --- state -------------------------------------------------------------------------------
X, Y, PSI, U, V, R = 0, 1, 2, 3, 4, 5
ETA = slice(0, 3)
NU = slice(3, 6)
XD0 = 6  # X_d occupies XD0 .. XD0 + 2 (X_d,j at XD0 + j, j = 0, 1, 2)
XD = slice(XD0, XD0 + 3)
LAMBDA2 = 9
CHI2 = 10
MHAT0 = 11  # m_hat occupies MHAT0 .. MHAT0 + 2 (m_jj hat at MHAT0 + j)
MHAT = slice(MHAT0, MHAT0 + 3)
THETA_HAT = 14
N_STATE = 15
#: a short name of each state slot, in index order (labels for tables and messages)
STATE_NAMES = (
    "x",
    "y",
    "psi",
    "u",
    "v",
    "r",
    "X_d1",
    "X_d2",
    "X_d3",
    "lambda2",
    "chi2",
    "m11_hat",
    "m22_hat",
    "m33_hat",
    "theta_hat",
)

# --- parameter vector p ------------------------------------------------------------------
# vehicle (true plant)
P_M11, P_M22, P_M33 = 0, 1, 2  # kg, kg, kg m^2
P_XU, P_XUU = 3, 4  # d11 = P_XU + P_XUU |u|, kg/s and kg/m
P_YV, P_YVV = 5, 6  # d22 = P_YV + P_YVV |v|
P_NR, P_NRR = 7, 8  # d33 = P_NR + P_NRR |r|, kg m^2/s and kg m^2
# gains
P_K1 = 9  # K1 diagonal: 9, 10, 11 (1/s)
P_K2 = 12  # K2 (m/s)
P_K3_11, P_K3_12, P_K3_22, P_K3_23, P_K3_33 = 13, 14, 15, 16, 17
P_GAMMA = 18  # gamma of (26)
P_GAMMA_CHI = 19  # gamma_chi of (30)
P_GAMMA_THETA = 20  # Gamma of (34)
P_SIGMA = 21  # sigma of (34)
P_H = 22  # H_1..H_3: 22, 23, 24
P_OMEGA = 25  # Omega_1..Omega_3: 25, 26, 27
P_TD = 28  # T_d of (18), s
P_DELTA = 29  # delta of (5), m^2
# funnel (7)-(8), per axis j = 0 (x), 1 (y), 2 (psi): FUNNEL_STRIDE numbers each, the
# field FUNNEL_* of axis j at P_FUNNEL + FUNNEL_STRIDE j + FUNNEL_*
P_FUNNEL = 30
FUNNEL_EBAR0, FUNNEL_EBAR_INF = 0, 1  # upper bound at t = 0 and as t -> inf (m or rad)
FUNNEL_ELOW0, FUNNEL_ELOW_INF = 2, 3  # lower-bound magnitude at t = 0 and as t -> inf
FUNNEL_MU = 4  # decay rate, 1/s
FUNNEL_STRIDE = 5
# options (integer codes stored as floats)
P_LAW = 45  # LAW_PPC | LAW_COM
P_HEADING = 46  # HEADING_TANGENT | HEADING_LOS
P_APPROACH = 47  # APPROACH_TOWARD | APPROACH_LITERAL
P_BLEND = 48  # BLEND_WRAP | BLEND_LITERAL
P_NORM = 49  # NORM_SPECTRAL | NORM_FRO
P_WRAP_ERR = 50  # 1: wrap e_psi to (-pi, pi]; 0: raw difference
# reference: N_REF numbers from P_REF on, their meaning depends on the kind (the formulas
# are in reference.py); the waypoint kind keeps its spline in the table instead
P_REF_KIND = 51
P_REF = 52
N_REF = 8
P_PAPER_SPEED, P_PAPER_AMPLITUDE, P_PAPER_RATE = 52, 53, 54  # m/s, m, rad/s
P_CIRCLE_CX, P_CIRCLE_CY, P_CIRCLE_RADIUS = 52, 53, 54  # m
P_CIRCLE_RATE, P_CIRCLE_PHASE = 55, 56  # rad/s, rad
P_EIGHT_CX, P_EIGHT_CY, P_EIGHT_AX, P_EIGHT_AY = 52, 53, 54, 55  # centre and half-widths, m
P_EIGHT_RATE = 56  # rad/s
P_LINE_X0, P_LINE_Y0, P_LINE_SPEED, P_LINE_COURSE = 52, 53, 54, 55  # m, m, m/s, rad
# disturbance: N_DIST numbers from P_DIST on, by kind
P_DIST_KIND = 60
P_DIST = 61
N_DIST = 4
P_DIST_SCALE = 61  # paper-49, paper-50: factor on f(t)
P_CURRENT_SPEED, P_CURRENT_DIRECTION = 61, 62  # current: m/s, rad (the way it flows to)
# actuator limits (<= 0 means no limit)
P_TAU_U_MAX = 65  # N
P_TAU_R_MAX = 66  # N m
# table offsets inside the auxiliary table array `tab`
P_TAB_REF = 67  # start of the reference table (waypoint spline), -1 if none
P_TAB_DIST = 68  # start of the disturbance table (Gauss-Markov samples), -1 if none
P_STOP_FUNNEL = 69  # 1: stop the run when an error reaches its funnel bound
P_STOP_SWAY = 70  # 1: stop the run when |X_d2 - v| >= K2
N_PARAM = 71

LAW_PPC, LAW_COM = 0, 1
HEADING_TANGENT, HEADING_LOS = 0, 1
APPROACH_TOWARD, APPROACH_LITERAL = 0, 1
BLEND_WRAP, BLEND_LITERAL = 0, 1
NORM_SPECTRAL, NORM_FRO = 0, 1

REF_PAPER, REF_CIRCLE, REF_FIGURE8, REF_LINE, REF_WAYPOINTS = 0, 1, 2, 3, 4
DIST_NONE, DIST_PAPER49, DIST_PAPER50, DIST_CURRENT, DIST_GAUSS_MARKOV = 0, 1, 2, 3, 4

# --- auxiliary outputs computed alongside the derivative ---------------------------------
A_XD, A_YD, A_PSID, A_PSI_ALPHA = 0, 1, 2, 3
A_E = 4  # e_x, e_y, e_psi: 4, 5, 6
A_EBAR = 7  # upper bounds: 7, 8, 9
A_ELOW = 10  # lower-bound magnitudes: 10, 11, 12
A_TAU_U, A_TAU_R = 13, 14  # applied (after saturation, if any)
A_N2 = 15
A_XD2_MISMATCH = 16  # X_d2 - v
A_D = 17  # body-frame disturbance: 17, 18, 19
N_AUX = 20
