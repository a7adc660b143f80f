"""The models the integrators can advance, by code.

The integrators call :func:`rhs`, :func:`stop` and :func:`jacobian` with a model code
instead of receiving model functions as arguments: a compiled function that takes another
compiled function as an argument is keyed on that argument's identity, which is new in every
process, so it could not be cached on disk (numba issue #6251) and every process compiled the
integrators from scratch. Dispatching on an int costs one predictable branch per call, and
every function here and in :mod:`sim_core.integrators` is cached.

Models: ``MODEL_CLOSED_LOOP`` (:func:`sim_core.closed_loop.closed_loop`, the product) and
``MODEL_LINEAR`` (:mod:`sim_core.linear`, y' = A y, the integrators' reference problem).
"""

from __future__ import annotations

from sim_core._jit import jit
from sim_core._types import FloatArray
from sim_core.closed_loop import check, closed_loop
from sim_core.jacobian import closed_loop_jacobian
from sim_core.linear import linear, linear_check, linear_jacobian

MODEL_CLOSED_LOOP, MODEL_LINEAR = 0, 1


@jit
def rhs(
    model: int, t: float, y: FloatArray, p: FloatArray, tab: FloatArray, dy: FloatArray, aux: FloatArray
) -> None:
    """The model ``f(t, y, p, tab, dy, aux)``: dy/dt into ``dy``, its outputs into ``aux``."""
    if model == MODEL_LINEAR:
        linear(t, y, p, tab, dy, aux)
    else:
        closed_loop(t, y, p, tab, dy, aux)


@jit
def stop(model: int, t: float, y: FloatArray, aux: FloatArray, p: FloatArray) -> int:
    """The model's stop test after an accepted step: 0 to carry on, else an event code."""
    if model == MODEL_LINEAR:
        return linear_check(t, y, aux, p)
    return check(t, y, aux, p)


@jit
def jacobian(model: int, t: float, y: FloatArray, p: FloatArray, tab: FloatArray, jac: FloatArray) -> bool:
    """Write df/dy into ``jac`` and return True, or return False where the model has no
    analytic Jacobian (the integrator then takes finite differences). Both have one."""
    if model == MODEL_LINEAR:
        linear_jacobian(t, y, p, tab, jac)
    else:
        closed_loop_jacobian(t, y, p, tab, jac)
    return True
