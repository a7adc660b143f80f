"""Data shaped for uPlot (no viser imports): the rows of the rolling window, gaps where a
value is not finite, and a y-range that keeps the law's first spikes from flattening the rest.

Tested alone (tests/web/test_view.py); ``web.plots`` draws what they return.
"""

from __future__ import annotations

import numpy as np

from sim_core.sampling import even_indices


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
