"""y' = A y: a reference problem with a closed form, for the integrators' tests and benches.

Its parameter vector is ``p = [n, t_event, A row-major]``. It writes ``aux = [t, y_0]`` so
that a record grid's aux rows can be checked, and its stop test returns
:data:`EV_LINEAR_T` once ``t >= t_event > 0``. Its Jacobian is A itself.
"""

from __future__ import annotations

from sim_core._jit import jit
from sim_core._types import FloatArray

EV_LINEAR_T = 9  # the stop test's event code (any code the closed loop does not use)
N_AUX_LINEAR = 2


@jit
def linear(t: float, y: FloatArray, p: FloatArray, tab: FloatArray, dy: FloatArray, aux: FloatArray) -> None:
    """dy = A y, aux = [t, y_0]."""
    n = y.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += p[2 + i * n + j] * y[j]
        dy[i] = acc
    aux[0] = t
    aux[1] = y[0]


@jit
def linear_check(t: float, y: FloatArray, aux: FloatArray, p: FloatArray) -> int:
    """EV_LINEAR_T once t >= t_event > 0, else 0."""
    if p[1] > 0.0 and t >= p[1]:
        return EV_LINEAR_T
    return 0


@jit
def linear_jacobian(t: float, y: FloatArray, p: FloatArray, tab: FloatArray, jac: FloatArray) -> None:
    """d(A y)/dy = A."""
    n = y.shape[0]
    for i in range(n):
        for j in range(n):
            jac[i, j] = p[2 + i * n + j]
