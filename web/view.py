"""Pure pieces of the dashboard: geometry, colours, decimation, wording (no viser imports).

Everything here is a function of numbers in, numbers or text out, so it is tested alone
(tests/web/test_view.py). The scene uses the inertial frame of the simulation directly:
x to the right, y up the screen, psi counter-clockwise from +x about +z.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import ValidationError
from pydantic.fields import FieldInfo

from server.model import EndCause, RunStatus, RunView
from sim_core.compiled import compile_scenario
from sim_core.errors import field_path, sentence
from sim_core.presets import changes, changes_text
from sim_core.reference import position_reference
from sim_core.sampling import even_indices
from sim_core.scenario import Scenario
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
    r, g, b = (int(round(v)) for v in rgb)
    return r, g, b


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


def xyz(v: np.ndarray | tuple[float, ...]) -> tuple[float, float, float]:
    """A point as the (x, y, z) float triple viser's handles take."""
    x, y, z = (float(c) for c in v)
    return x, y, z


def yaw_wxyz(psi: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by ``psi`` (rad) about +z."""
    return (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))


def hull_mesh(
    length: float = 3.0, radius: float = 0.3, n_ring: int = 16, n_len: int = 14
) -> tuple[np.ndarray, np.ndarray]:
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
    verts += [
        (-length / 2 + 0.1, 0.0, 0.0),
        (-length / 2 + 0.7, 0.0, radius),
        (-length / 2 + 0.05, 0.0, radius * 2.6),
    ]
    faces += [(base, base + 1, base + 2), (base, base + 2, base + 1)]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


def reference_path(scenario: Scenario, n: int = 800) -> np.ndarray:
    """The reference (x_d, y_d) of a scenario over its duration, (n, 2) m, from sim_core."""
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
    return start + even_indices(n - start, max_points)


def finite(a: np.ndarray) -> np.ndarray:
    """NaN for non-finite values (uPlot draws a gap)."""
    a = np.asarray(a, dtype=np.float64)
    return np.ascontiguousarray(np.where(np.isfinite(a), a, np.nan))


# --- words --------------------------------------------------------------------------------

DEFAULT_PRESET = "demo-sinusoid"  # what a new tab opens with (and demo mode shows)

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


def scenario_label(scenario: Scenario | dict) -> str:
    """What a run is, truthfully: its preset's label, and when it differs from that preset
    (gains, funnel, duration, ...; the law is said apart), what differs:
    "Paper, Case 1 (printed gains), modified: K2 = 1200, delta = 0.02"."""
    if isinstance(scenario, dict):
        raw = scenario
        try:
            scenario = Scenario.from_record(raw)
        except ValueError:
            return str(raw.get("name") or "?")
    label = PRESET_LABELS.get(scenario.name, scenario.name)
    found = changes(scenario, ignore=frozenset({"controller.law"}))
    return f"{label}, modified: {changes_text(found)}" if found else label


#: the results table: (metric key, label, unit, which is better: "lower" | "higher" | None)
METRIC_ROWS = (
    ("settling_e_x", "settling time of e_x", "s", "lower"),
    ("settling_e_y", "settling time of e_y", "s", "lower"),
    ("settling_e_psi", "settling time of e_psi", "s", "lower"),
    ("iae_norm", "integral of ‖e‖", "", "lower"),
    ("max_abs_tau_u", "max |tau_u|", "N", "lower"),
    ("max_abs_tau_r", "max |tau_r|", "N m", "lower"),
    ("max_abs_tau_u_after_1s", "max |tau_u| after 1 s", "N", "lower"),
    ("max_abs_tau_r_after_1s", "max |tau_r| after 1 s", "N m", "lower"),
    ("min_funnel_margin", "min funnel margin (share of its width)", "", "higher"),
    ("t_recorded", "simulated time", "s", None),
)

LAW_NAMES = {"ppc": "paper (32)", "com": "comparison (51)"}
#: the laws as the subject of a sentence (expert mode: "the comparison law (51) runs on")
LAW_SUBJECTS = {"ppc": "the paper's law (32)", "com": "the comparison law (51)"}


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


def better_of(values: dict[str, float | None], better: str | None) -> str | None:
    """Which law did better on one metric, or None (a tie, a missing value, no order).

    A missing settling time means the error never settled: the law with a time wins.
    """
    if better is None or len(values) != 2:
        return None
    (la, a), (lb, b) = values.items()
    if a is None or b is None:
        return (la if b is None else lb) if (a is None) != (b is None) and better == "lower" else None
    if a == b or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return la if (a < b) == (better == "lower") else lb


def metrics_table(by_law: dict[str, dict]) -> str:
    """A markdown table: one row per metric, a column per law (``ppc``, ``com``) and, for two
    laws, a column saying which did better."""
    laws = list(by_law)
    if not laws:
        return "_No results yet: press Run._"
    two = len(laws) == 2
    head = (
        "| metric | " + " | ".join(LAW_NAMES.get(law, law) for law in laws) + (" | better |" if two else " |")
    )
    sep = "|---|" + "---:|" * len(laws) + ("---|" if two else "")
    lines = [head, sep]
    for key, label, unit, better in METRIC_ROWS:
        values = {law: (by_law[law] or {}).get(key) for law in laws}
        if all(v is None for v in values.values()) and key.startswith("max_abs"):
            continue
        label = (f"{label} ({unit})" if unit else label).replace("|", "\\|")
        cells = " | ".join(fmt_number(values[law]) for law in laws)
        if two:
            win = better_of(values, better)
            cells += f" | {LAW_NAMES.get(win, win) if win else ''}"
        lines.append(f"| {label} | {cells} |")
    return "\n".join(lines)


def robust_limit(
    values: np.ndarray, q: float = 99.0, headroom: float = 1.25, clip_above: float = 4.0
) -> tuple[float, float]:
    """(limit, peak): a symmetric y-range ``±limit`` and the largest finite |value|.

    The inputs of the paper's law spike to 1e10 N in the first milliseconds and chatter at
    1e3-1e4 N after; a range fitted to the spike draws the rest as a flat line, and tick
    labels of 1e10 do not fit the axis. So when the peak is more than ``clip_above`` times
    the ``q``-th percentile of |values|, the range holds that percentile (with
    ``headroom``) and the panel says the peak is off it (``peak > limit``); otherwise
    the range holds everything.
    """
    a = np.abs(np.asarray(values, dtype=np.float64)).ravel()
    a = a[np.isfinite(a)]
    peak = float(a.max()) if a.size else 0.0
    if peak <= 0.0:
        return 1.0, peak
    typical = float(np.percentile(a, q))
    if peak > clip_above * typical:
        return typical * headroom, peak
    return peak * headroom, peak


def run_label(run: RunView) -> str:
    """One line for a run in the history list: when (UTC), scenario, law, outcome, id."""
    when = run.created.strftime("%m-%d %H:%M:%S")
    law = LAW_NAMES.get(run.law, "?")
    t = run.progress.t
    at = f" at {t:.1f} s" if math.isfinite(t) else ""
    return f"{when} · {scenario_label(run.scenario)} · {law} · {run.status}{at} · {run.id}"


def event_line(event: dict) -> str:
    """One line of a run's event log: ``t = 12.31 s: K2 = 1200, delta = 0.02``."""
    kind = event.get("type")
    t = event.get("t")
    when = f"t = {t:.2f} s" if isinstance(t, int | float) and math.isfinite(t) else "t = ?"
    if kind == "set_gains":
        parts = []
        for k, v in (event.get("changes") or {}).items():
            vals = v if isinstance(v, list | tuple) else [v]
            parts.append(f"{k} = " + ", ".join(f"{x:.4g}" for x in vals))
        return f"{when}: " + ("; ".join(parts) or "gains unchanged")
    if kind == "speed":
        speed = event.get("speed")
        return f"{when}: speed " + ("as fast as possible" if speed == "max" else f"{speed:g}x")
    return f"{when}: {({'pause': 'paused', 'resume': 'resumed'}).get(str(kind), kind)}"


def event_log(events: list[dict], last: int = 6) -> str:
    """The newest ``last`` events as a markdown list (empty when there are none)."""
    if not events:
        return ""
    lines = [f"- {event_line(e)}" for e in events[-last:]]
    more = len(events) - last
    head = f"**Events** ({more} earlier not shown)" if more > 0 else "**Events**"
    return head + "\n\n" + "\n".join(lines)


#: the smallest change that holds both paper cases (K2 study, docs/reproduction/)
SWAY_FIX = {"K2": 1200.0, "delta": 0.02}


def suggested_fix(end_cause: EndCause | None) -> dict[str, float] | None:
    """Gains that would hold a run lost to the sway mismatch (|X_d2 - v| reached K2)."""
    return dict(SWAY_FIX) if end_cause is EndCause.SWAY_MISMATCH else None


def fix_sentence(fix: dict, plain: bool = False) -> str:
    """What the Try-the-fix button (shown just above this sentence) does, and why.

    ``plain``: demo mode's words, without the reference to the reproduction notes."""
    change = " with ".join(f"{k} = {v:g}" for k, v in fix.items())
    if plain:
        return (
            f"**Try the fix** sets {change}: the smallest change that keeps the vehicle in "
            "both of the paper's cases. Then press **Run** again."
        )
    return (
        f"**Try the fix** sets the smallest change that holds both of the paper's cases on "
        f"our grid, {change} (docs/reproduction); then Run again."
    )


def left_funnel(margin: float | None) -> bool:
    """Whether a run's errors reached or left their funnels' bounds at some time: its
    ``min_funnel_margin`` (sim_core.metrics: 0 on a bound, < 0 outside) is not above 0, the
    studies' "not held" (studies.kpis). Only the comparison law (51) can go to its end so: it
    does not use the funnels, and its runs are not stopped at them (the paper's law's are)."""
    return margin is not None and math.isfinite(margin) and margin <= 0


def ordinal(n: int) -> str:
    """1st, 2nd, 3rd, 4th, ..., 11th, 12th, 13th, 21st."""
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def queue_sentence(position: int, wait_s: float | None) -> str:
    """Where a queued run stands: ``Waiting for the server: 2nd in line, about 10 s.``"""
    if wait_s is None:
        when = "its start depends on runs that are paused or run as fast as possible"
    elif wait_s < 1.0:
        when = "starting in a moment"
    else:
        when = f"about {wait_s:.0f} s" if wait_s < 90 else f"about {wait_s / 60:.0f} min"
    return (
        f"Waiting for the server: **{ordinal(position)} in line**, {when}. The runs already "
        "playing use all the computing time it gives runs; this one starts as soon as one ends."
    )


def status_sentence(
    status: RunStatus | str,
    reason: str | None,
    t: float | None,
    law: str = "ppc",
    margin: float | None = None,
) -> str:
    """What happened to a run, in plain words (``margin``: its ``min_funnel_margin``, which
    says whether a run that went to its end kept its errors in their funnels)."""
    who = "The paper's law" if law == "ppc" else "The comparison law"
    when = f" at t = {t:.2f} s" if t is not None and math.isfinite(t) else ""
    if status == RunStatus.FINISHED:
        if left_funnel(margin):
            return (
                f"{who} ran to the end{when}, but its errors left their funnels (minimum funnel "
                f"margin {margin:.2f}; 0 is on a bound, below 0 outside): it does not use them."
            )
        return f"{who} held all three errors inside their funnels to the end{when}."
    if status == RunStatus.DIVERGED:
        if reason:
            return f"{who} lost the vehicle: {reason.rstrip('.')}."
        return (
            f"{who} lost the vehicle{when}: an error reached its funnel bound, where the "
            "transformed error is infinite and the law has no answer, so the run stopped."
        )
    if status == RunStatus.CANCELLED:
        return f"Stopped{when}."
    if status == RunStatus.FAILED:
        return f"The run failed: {reason or 'its worker stopped'}."
    if status in (RunStatus.RUNNING, RunStatus.QUEUED):
        return f"{who} is running{when}."
    if status == RunStatus.PAUSED:
        return f"Paused{when}."
    return f"{status}{when}" + (f": {reason}" if reason else "")


# --- demo mode ------------------------------------------------------------------------------

#: demo mode names the laws in plain words
PLAIN_LAW_NAMES = {"ppc": "the new controller", "com": "the standard controller"}

#: what each end cause means, for someone who does not program ({who}: the controller)
PLAIN_ENDS: dict[EndCause, str] = {
    EndCause.COMPLETED: "{who} kept the vehicle inside every promised bound, all the way to the end.",
    EndCause.FUNNEL_EXIT: "{who} broke its promise{when}: the vehicle left the region it must stay in.",
    EndCause.SWAY_MISMATCH: (
        "{who} lost the vehicle{when}: it began sliding sideways faster than the controller can correct."
    ),
    EndCause.NON_FINITE: "{who} pushed so hard{when} that the numbers blew up, so the run stopped.",
    EndCause.STEP_UNDERFLOW: "The motion became too violent to follow{when}, so the run stopped.",
    EndCause.STEP_BUDGET: "The motion became too violent to follow{when}, so the run stopped.",
    EndCause.CANCELLED: "Stopped{when}.",
    EndCause.PAUSED_TIMEOUT: "Stopped: it was paused for too long.",
    EndCause.WORKER_DIED: "Something went wrong on the server, and the run stopped.",
    EndCause.ERROR: "Something went wrong on the server, and the run stopped.",
    EndCause.CHUNK_BUDGET: (
        "These settings made the simulation too slow to share the server{when}, so the run stopped."
    ),
    EndCause.INTERRUPTED: "The server restarted while this run was going.",
}


#: a run that went to its end with its errors out of their funnels at some time (the
#: comparison law, which does not use them): COMPLETED's sentence would not be true
PLAIN_COMPLETED_OUTSIDE = (
    "{who} made it to the end, but the vehicle did not stay inside the promised bounds: "
    "it was not built to keep them."
)


def plain_end(
    end_cause: EndCause | str | None, t: float | None, law: str = "ppc", margin: float | None = None
) -> str | None:
    """The sentence of ``PLAIN_ENDS`` for an ended run (None for an unknown cause);
    ``margin``: its ``min_funnel_margin`` (a completed run whose errors left their funnels
    gets ``PLAIN_COMPLETED_OUTSIDE``)."""
    try:
        cause = EndCause(end_cause) if end_cause is not None else None
    except ValueError:
        return None
    template = PLAIN_ENDS[cause] if cause is not None else None
    if cause == EndCause.COMPLETED and left_funnel(margin):
        template = PLAIN_COMPLETED_OUTSIDE
    if template is None:
        return None
    who = PLAIN_LAW_NAMES.get(law, "the controller")
    when = f" after {t:.0f} seconds" if t is not None and math.isfinite(t) and t >= 1 else ""
    text = template.format(who=who, when=when)
    return text[0].upper() + text[1:]


VISITS_COOKIE = "auv_ppc_visits"  # page loads of this browser, counted by GET /
DEMO_COOKIE = "auv_ppc_demo"  # "1" or "0": set by GET /?demo=1|0, wins over the count


def _visits(cookie: str | None) -> int:
    """The visit count a cookie holds (a missing or bad value counts 0)."""
    try:
        n = int(cookie or 0)
    except ValueError:
        n = 0
    return min(max(n, 0), 10**6)


def visits_after_load(cookie: str | None) -> int:
    """The visit count GET / stores: one more than the browser sent."""
    return _visits(cookie) + 1


def demo_on(visits_cookie: str | None, demo_cookie: str | None) -> bool:
    """Whether a new tab starts in demo mode: an explicit ?demo= choice, else on the first
    visit only. The websocket of a tab carries the count its page load stored, so the first
    visit's tab sees 1 (and a browser that keeps no cookies sees none: demo mode too)."""
    if demo_cookie in ("0", "1"):
        return demo_cookie == "1"
    return _visits(visits_cookie) <= 1


# --- the funnel region drawn in 3D ------------------------------------------------------------

#: the four edges of the funnel rectangle: (axis, side), side +1 the upper bound ebar, -1 the
#: lower bound elow; in this order in ``funnel_edges``
FUNNEL_EDGES = (("x", 1), ("x", -1), ("y", 1), ("y", -1))


def side_closeness(e: float, ebar: float, elow: float, side: int) -> float:
    """How close ``e`` is to one bound of ``-elow < e < ebar``: 0 when it is on the other
    side of zero, 1 on (or past) the bound; a non-finite value gives 1."""
    if not all(math.isfinite(v) for v in (e, ebar, elow)):
        return 1.0
    bound = ebar if side > 0 else elow
    if bound <= 0:
        return 1.0
    return float(min(1.0, max(0.0, side * e) / bound))


def funnel_edges(
    row: np.ndarray, thickness: float
) -> list[tuple[tuple[float, float], tuple[float, float], float]]:
    """The outline of the funnel region at ``row`` as four bars, in the order of
    ``FUNNEL_EDGES`` (the edge x = x_d + ebar_x first): each its centre (x, y), its size
    (in x, in y; ``thickness`` across) and how close the vehicle is to that bound (0 .. 1)."""
    xd, yd = float(row[COL["x_d"]]), float(row[COL["y_d"]])
    x0, x1 = xd - float(row[COL["elow_x"]]), xd + float(row[COL["ebar_x"]])
    y0, y1 = yd - float(row[COL["elow_y"]]), yd + float(row[COL["ebar_y"]])
    w, h, t = x1 - x0 + thickness, y1 - y0 + thickness, thickness
    shapes = (
        ((x1, (y0 + y1) / 2), (t, h)),
        ((x0, (y0 + y1) / 2), (t, h)),
        (((x0 + x1) / 2, y1), (w, t)),
        (((x0 + x1) / 2, y0), (w, t)),
    )
    out = []
    for (axis, side), (centre, size) in zip(FUNNEL_EDGES, shapes):
        e, ebar, elow = (float(row[COL[f"{k}_{axis}"]]) for k in ("e", "ebar", "elow"))
        out.append((centre, size, side_closeness(e, ebar, elow, side)))
    return out


def offending_bound(row: np.ndarray) -> tuple[str, int]:
    """The (axis, side) of ``FUNNEL_EDGES`` plus ("psi", +-1) whose bound the error is
    nearest (or furthest past): where a diverged run left its funnel."""
    best, where = -1.0, ("x", 1)
    for axis in ("x", "y", "psi"):
        e, ebar, elow = (float(row[COL[f"{k}_{axis}"]]) for k in ("e", "ebar", "elow"))
        for side in (1, -1):
            bound = ebar if side > 0 else elow
            ratio = side * e / bound if math.isfinite(e) and bound > 0 else math.inf
            if ratio > best:
                best, where = ratio, (axis, side)
    return where


def half_width_text(ebar: float, elow: float, unit: str, digits: int = 2) -> str:
    """The funnel's half-widths as written beside it: "±0.80 m" when the two bounds agree
    to the digits shown, else "+0.80 / −0.50 m"."""
    if not (math.isfinite(ebar) and math.isfinite(elow)):
        return f"? {unit}"
    a, b = f"{ebar:.{digits}f}", f"{elow:.{digits}f}"
    return f"±{a} {unit}" if a == b else f"+{a} / −{b} {unit}"


def heading_rays(row: np.ndarray, radius: float) -> list[tuple[tuple[float, float], float]]:
    """The allowed heading range as two rays of length ``radius`` from the vehicle, at
    psi_alpha - elow_psi and psi_alpha + ebar_psi (e_psi = psi - psi_alpha must stay
    between them): each ray's midpoint (x, y) and its angle (rad)."""
    x, y = float(row[COL["x"]]), float(row[COL["y"]])
    centre = float(row[COL["psi_alpha"]])
    out = []
    for a in (centre - float(row[COL["elow_psi"]]), centre + float(row[COL["ebar_psi"]])):
        out.append(((x + radius / 2 * math.cos(a), y + radius / 2 * math.sin(a)), a))
    return out


# --- honest inputs (issue 9 item 5) -------------------------------------------------------------

#: pydantic's error types for a number outside its field's range (or not a number): such an
#: entry is refused where it is typed, and the input keeps its previous value
RANGE_ERRORS = frozenset(
    {"greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number", "float_parsing"}
)


def _field_info(path: Sequence[int | str]) -> Any:
    """The pydantic FieldInfo of a dotted Scenario path (tuple elements by index), or None."""
    model: Any = Scenario
    info: Any = None
    for part in path:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            args = typing.get_args(info.annotation if info is not None else None)
            if not args:
                return None
            element = args[min(int(part), len(args) - 1)]
            infos = [m for m in typing.get_args(element)[1:] if isinstance(m, FieldInfo)]
            info = infos[0] if infos else None
            model = None
            continue
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return None
        info = fields[part]
        model = info.annotation
    return info


def fmt_bound(v: float) -> str:
    """A bound for a sentence: 3600, 1,000,000, 0.001, 1e-12."""
    v = float(v)
    return f"{v:,.0f}" if v.is_integer() and abs(v) < 1e9 else f"{v:g}"


def allowed_range(path: Sequence[int | str]) -> str | None:
    """The range the Scenario model allows a number field, in words ("more than 0 and at
    most 3600"), or None if it has no bounds (or is no field)."""
    info = _field_info(path)
    if info is None:
        return None
    words = []
    for m in info.metadata:
        for attr, word in (("gt", "more than"), ("ge", "at least"), ("lt", "less than"), ("le", "at most")):
            bound = getattr(m, attr, None)
            if bound is not None:
                words.append(f"{word} {fmt_bound(bound)}")
    return " and ".join(words) or None


def refusal(exc: ValidationError) -> tuple[list[str], list[str]]:
    """The Scenario model's errors, in words: (entries out of their field's range, with the
    range allowed; every other refusal, such as a start outside its funnel)."""
    out_of_range, other = [], []
    for err in exc.errors():
        path = field_path(err["loc"])
        where = ".".join(str(x) for x in path)
        rule = sentence(err)
        if err["type"] in RANGE_ERRORS:
            allowed = allowed_range(path)
            rule = f"must be {allowed} (got {err['input']!r})" if allowed else rule
            out_of_range.append(f"{where}: {rule}" if where else rule)
        else:
            other.append(f"{where}: {rule}" if where else rule)
    return out_of_range, other
