"""Finite-difference derivatives for the tests (independent of sim_core).

Five-point central stencils: truncation error O(h^4), rounding error ~ eps |f| / h (first
derivative) and ~ eps |f| / h^2 (second derivative).
"""

from __future__ import annotations

import numpy as np


def d1(f, t: float, h: float):
    """df/dt at t, 5-point stencil; f may return a scalar or an array."""
    fp2, fp1, fm1, fm2 = (np.asarray(f(t + k * h), dtype=float) for k in (2, 1, -1, -2))
    return (-fp2 + 8.0 * fp1 - 8.0 * fm1 + fm2) / (12.0 * h)


def d2(f, t: float, h: float):
    """d^2f/dt^2 at t, 5-point stencil."""
    fp2, fp1, f0, fm1, fm2 = (np.asarray(f(t + k * h), dtype=float) for k in (2, 1, 0, -1, -2))
    return (-fp2 + 16.0 * fp1 - 30.0 * f0 + 16.0 * fm1 - fm2) / (12.0 * h * h)


def d1_angle(f, t: float, h: float):
    """d(angle)/dt for an angle that may jump by 2 pi (atan2 range): differences are wrapped."""

    def wrapped(k):
        return np.remainder(f(t + k * h) - f(t) + np.pi, 2.0 * np.pi) - np.pi

    return (-wrapped(2) + 8.0 * wrapped(1) - 8.0 * wrapped(-1) + wrapped(-2)) / (12.0 * h)
