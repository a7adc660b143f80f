"""Pure pieces of the dashboard: geometry, colours, decimation, wording (no viser imports).

Everything here is a function of numbers in, numbers or text out, so it is tested alone
(tests/web/test_view.py). The scene uses the inertial frame of the simulation directly:
x to the right, y up the screen, psi counter-clockwise from +x about +z.
"""

from __future__ import annotations

import math

import numpy as np

from sim_core.simulate import COLUMNS

#: column index by name (the rows streamed by the run service have these columns)
COL = {name: i for i, name in enumerate(COLUMNS)}


# --- funnel region ------------------------------------------------------------------------


def funnel_closeness(e: float, ebar: float, elow: float) -> float:
    """How close an error is to its funnel bound: 0 at the centre, 1 on the bound.

    The funnel is ``-elow < e < ebar``; a positive error is measured against ``ebar``,
    a negative one against ``elow``. Outside the funnel (or a non-finite value) gives 1.
    """
    bound = ebar if e >= 0 else elow
    if not (math.isfinite(e) and math.isfinite(bound)) or bound <= 0:
        return 1.0
    return float(min(1.0, abs(e) / bound))


def closeness_color(c: float) -> tuple[int, int, int]:
    """Green (0, far from the bound) through amber (0.5) to red (1, on the bound)."""
    c = float(np.clip(c, 0.0, 1.0)) if math.isfinite(c) else 1.0
    green, amber, red = np.array((40, 170, 80)), np.array((240, 180, 30)), np.array((220, 40, 40))
    rgb = green + (amber - green) * (c / 0.5) if c <= 0.5 else amber + (red - amber) * ((c - 0.5) / 0.5)
    return tuple(int(round(v)) for v in rgb)


def funnel_box(row: np.ndarray) -> tuple[tuple[float, float], tuple[float, float], float]:
    """The prescribed-performance region in the plane around the reference point.

    The vehicle position ``(x, y) = (x_d + e_x, y_d + e_y)`` must stay in the box
    ``x_d + (-elow_x, ebar_x)`` by ``y_d + (-elow_y, ebar_y)``. Returns its centre, its size
    (width in x, height in y, m) and the closeness to the nearer bound (0 .. 1).
    """
    xd, yd = row[COL["x_d"]], row[COL["y_d"]]
    ebx, elx = row[COL["ebar_x"]], row[COL["elow_x"]]
    eby, ely = row[COL["ebar_y"]], row[COL["elow_y"]]
    centre = (float(xd + (ebx - elx) / 2), float(yd + (eby - ely) / 2))
    size = (float(ebx + elx), float(eby + ely))
    c = max(funnel_closeness(row[COL["e_x"]], ebx, elx), funnel_closeness(row[COL["e_y"]], eby, ely))
    return centre, size, c


def yaw_wxyz(psi: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``psi`` (rad) about +z."""
    return (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))


def hull_mesh(length: float = 3.0, radius: float = 0.3, n_ring: int = 16,
              n_len: int = 14) -> tuple[np.ndarray, np.ndarray]:
    """A torpedo hull along +x (nose at +length/2) with a vertical tail fin.

    Returns (vertices (N, 3) float32, faces (M, 3) uint32). The body is a surface of
    revolution with a rounded nose and a tapered tail; the fin says which way is up and
    makes the heading readable from above.
    """
    s = np.linspace(-1.0, 1.0, n_len)
    # radius profile: blunt nose (s -> 1), long taper to the tail (s -> -1)
    nose = np.sqrt(np.clip(1 - s**4, 0, 1))
    tail = np.clip(0.25 + 0.75 * (1 + s) ** 0.6, 0, 1)
    prof = radius * np.where(s > 0, nose, tail)
    prof[0] = prof[-1] = 0.0
    xs = s * length / 2
    ang = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    verts = [(x, r * np.cos(a), r * np.sin(a)) for x, r in zip(xs, prof) for a in ang]
    faces = []
    for i in range(n_len - 1):
        for j in range(n_ring):
            a, b = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            c, d = a + n_ring, b + n_ring
            faces += [(a, c, b), (b, c, d)]
    # tail fin: a triangle standing on the tail, two-sided (two windings)
    base = len(verts)
    verts += [(-length / 2 + 0.1, 0.0, 0.0), (-length / 2 + 0.7, 0.0, radius),
              (-length / 2 + 0.05, 0.0, radius * 2.6)]
    faces += [(base, base + 1, base + 2), (base, base + 2, base + 1)]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


def reference_path(scenario, n: int = 800) -> np.ndarray:
    """The reference (x_d, y_d) of a scenario over its duration, (n, 2) m, from sim_core."""
    from sim_core.reference import position_reference
    from sim_core.scenario import compile_scenario

    p, tab = compile_scenario(scenario)
    ts = np.linspace(0.0, scenario.duration, n)
    return np.array([position_reference(t, p, tab)[:2] for t in ts], dtype=np.float64)


# --- plots --------------------------------------------------------------------------------


def rolling_window(t: np.ndarray, window_s: float, max_points: int) -> np.ndarray:
    """Indices of the rows to plot: the last ``window_s`` seconds, at most ``max_points``.

    Thinned evenly, always keeping the newest row, so the plot's right edge is "now".
    """
    n = len(t)
    if n == 0:
        return np.zeros(0, dtype=int)
    start = int(np.searchsorted(t, t[-1] - window_s, side="left"))
    idx = np.arange(start, n)
    if len(idx) > max_points:
        stride = len(idx) / max_points
        idx = idx[np.unique(np.r_[(np.arange(max_points - 1) * stride).astype(int), len(idx) - 1])]
    return idx


def finite(a: np.ndarray) -> np.ndarray:
    """NaN for non-finite values (uPlot draws a gap)."""
    a = np.asarray(a, dtype=np.float64)
    return np.ascontiguousarray(np.where(np.isfinite(a), a, np.nan))


# --- words --------------------------------------------------------------------------------

#: (label in the dropdown, preset name); the demo first
PRESET_LABELS = {
    "demo-sinusoid": "Demo: sinusoid in a cross current",
    "demo-circle": "Demo: circle",
    "demo-figure-eight": "Demo: figure eight",
    "paper-case-1": "Paper, Case 1 (printed gains)",
    "paper-case-2": "Paper, Case 2 (printed gains)",
    "paper-case-1-k2000": "Paper, Case 1, K2 = 2000, delta = 0.02",
    "paper-case-2-k2000": "Paper, Case 2, K2 = 2000, delta = 0.02",
}

METRIC_LABELS = {
    "settling_e_x": ("settling e_x", "s"),
    "settling_e_y": ("settling e_y", "s"),
    "settling_e_psi": ("settling e_psi", "s"),
    "iae_e_x": ("IAE e_x", "m s"),
    "iae_e_y": ("IAE e_y", "m s"),
    "iae_e_psi": ("IAE e_psi", "rad s"),
}


def fmt_number(v) -> str:
    """Four significant digits, or a dash for a missing value."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.4g}"
    return str(v)


def metrics_table(by_law: dict[str, dict]) -> str:
    """A markdown table: one row per metric, one column per law (``ppc``, ``com``)."""
    laws = list(by_law)
    if not laws:
        return "_No results yet: press Run._"
    keys: list[str] = []
    for m in by_law.values():
        for k, v in (m or {}).items():
            if k not in keys and not isinstance(v, dict | list):
                keys.append(k)
    names = {"ppc": "paper (32)", "com": "comparison (51)"}
    head = "| metric | " + " | ".join(names.get(law, law) for law in laws) + " |"
    sep = "|---|" + "---:|" * len(laws)
    lines = [head, sep]
    for k in keys:
        label, unit = METRIC_LABELS.get(k, (k, ""))
        label = f"{label} ({unit})" if unit else label
        cells = " | ".join(fmt_number((by_law[law] or {}).get(k)) for law in laws)
        lines.append(f"| {label} | {cells} |")
    return "\n".join(lines)


def status_sentence(status: str, reason: str | None, t: float | None, law: str = "ppc") -> str:
    """What happened to a run, in plain words."""
    who = "The paper's law" if law == "ppc" else "The comparison law"
    when = f" at t = {t:.2f} s" if t is not None and math.isfinite(t) else ""
    if status == "finished":
        return f"{who} held all three errors inside their funnels to the end{when}."
    if status == "diverged":
        if reason:
            return f"{who} lost the vehicle: {reason.rstrip('.')}."
        return (f"{who} lost the vehicle{when}: an error reached its funnel bound, where the "
                "transformed error is infinite and the law has no answer, so the run stopped.")
    if status == "cancelled":
        return f"Stopped{when}."
    if status == "failed":
        return f"The run failed: {reason or 'its worker stopped'}."
    if status in ("running", "queued"):
        return f"{who} is running{when}."
    if status == "paused":
        return f"Paused{when}."
    return f"{status}{when}" + (f": {reason}" if reason else "")
