"""Performance indices on the record grid (Table 1 and more).

* settling time of e_x, e_y, e_psi: the time from which the error stays within 0.1 m, 0.1 m,
  0.04 rad to the end of the run (Table 1's definition, NOTES item 12); None if it never does
  or the run did not reach its full duration;
* integral of ||e|| dt (e = [e_x, e_y, e_psi], 2-norm), ISE and ITAE per axis (trapezoid);
* max |tau_u|, max |tau_r| (whole run and after the first second), integral of tau^2 dt;
* minimum funnel margin: min over time and axes of the distance of e_j to its nearer bound,
  as a fraction of the funnel width (0.5 = centred, 0 = on the bound, < 0 = outside);
* final errors.
"""

from __future__ import annotations

import numpy as np

from sim_core._types import FloatArray

SETTLING_TOLERANCES = {"e_x": 0.1, "e_y": 0.1, "e_psi": 0.04}  # m, m, rad
_BOUNDS = {"e_x": ("ebar_x", "elow_x"), "e_y": ("ebar_y", "elow_y"), "e_psi": ("ebar_psi", "elow_psi")}


def settling_time(t: FloatArray, e: FloatArray, tol: float) -> float | None:
    """First time from which |e| <= tol holds on every later sample; None if not at the end."""
    if len(t) == 0 or not np.isfinite(e[-1]) or abs(e[-1]) > tol:
        return None
    outside = np.flatnonzero(~(np.abs(e) <= tol))
    if len(outside) == 0:
        return float(t[0])
    return float(t[outside[-1] + 1])


def _trapz(y: FloatArray, t: FloatArray, dt: FloatArray | None = None) -> float:
    """Trapezoid integral of y over t; ``dt`` is ``np.diff(t)`` if the caller has it."""
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * (np.diff(t) if dt is None else dt)))


def funnel_margins(e: FloatArray, upper: FloatArray, lower: FloatArray) -> FloatArray:
    """The distance of ``e`` to its nearer bound (``upper``, and ``lower`` as a magnitude), as
    a fraction of the funnel width: 0.5 centred, 0 on the bound, < 0 outside."""
    return np.minimum(upper - e, e + lower) / (upper + lower)


#: the columns the metrics read (every other column of ``data`` is ignored)
USED_COLUMNS = ("t", *SETTLING_TOLERANCES, *(b for pair in _BOUNDS.values() for b in pair), "tau_u", "tau_r")


def compute_metrics(data: dict[str, FloatArray], duration: float) -> dict[str, float | None]:
    """The metrics of the records in ``data`` (column -> array; the rows where e_x is
    finite count, i.e. those recorded before a run stopped)."""
    ok = np.isfinite(data["e_x"])
    if ok.all():  # a finished run: the columns as given (views), no copies
        cols = {k: np.ascontiguousarray(data[k]) for k in USED_COLUMNS}
    else:
        cols = {k: data[k][ok] for k in USED_COLUMNS}
    t = cols["t"]
    dt = np.diff(t)  # the same panels for every integral
    complete = len(t) > 0 and t[-1] >= duration - 1e-9
    m: dict[str, float | None] = {"t_recorded": float(t[-1]) if len(t) else 0.0}
    for axis, tol in SETTLING_TOLERANCES.items():
        m[f"settling_{axis}"] = settling_time(t, cols[axis], tol) if complete else None
    e_norm = np.sqrt(cols["e_x"] ** 2 + cols["e_y"] ** 2 + cols["e_psi"] ** 2)
    m["iae_norm"] = _trapz(e_norm, t, dt)
    for axis in SETTLING_TOLERANCES:
        e = cols[axis]
        m[f"ise_{axis}"] = _trapz(e * e, t, dt)
        m[f"itae_{axis}"] = _trapz(t * np.abs(e), t, dt)
    late = t > 1.0
    for u in ("tau_u", "tau_r"):
        a = np.abs(cols[u])
        m[f"max_abs_{u}"] = float(a.max()) if len(a) else None
        m[f"max_abs_{u}_after_1s"] = float(a[late].max()) if late.any() else None
        m[f"int_{u}_sq"] = _trapz(cols[u] ** 2, t, dt)
    margins = [funnel_margins(cols[axis], cols[hi], cols[lo]) for axis, (hi, lo) in _BOUNDS.items()]
    m["min_funnel_margin"] = float(np.min(margins)) if len(t) else None
    for axis in SETTLING_TOLERANCES:
        m[f"final_{axis}"] = float(cols[axis][-1]) if len(t) else None
    return m
