"""Thinning a series evenly: the one decimation rule of the project.

The recorded rows are decimated for streaming, for slow clients, for a late joiner's
history, for replays and for plots; each keeps the first and the newest row, so a thinned
series still starts at the start and ends at "now".
"""

from __future__ import annotations

import numpy as np

from sim_core._types import IntArray


def even_indices(n: int, keep: int) -> IntArray:
    """At most ``keep`` indices of ``range(n)``, evenly spaced, 0 and n - 1 included.

    All of ``range(n)`` when ``n <= keep``. Rounding can make two positions meet, so a
    result may hold a few fewer than ``keep`` indices, never more, always sorted.
    """
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    if n <= keep:
        return np.arange(n, dtype=np.int64)
    if keep <= 1:
        return np.array([n - 1], dtype=np.int64)
    return np.unique(np.linspace(0, n - 1, keep).round().astype(np.int64))


def thin_rows(rows: np.ndarray, keep: int) -> np.ndarray:
    """At most ``keep`` rows of ``rows``, evenly spaced, the first and the last kept (the
    array itself when it is short enough: no copy)."""
    return rows if len(rows) <= keep else rows[even_indices(len(rows), keep)]


def strided_indices(n: int, stride: float) -> IntArray:
    """Every ``stride``-th index of ``range(n)`` (a float stride: rounded down), plus n - 1."""
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    stride = max(1.0, stride)
    return np.unique(np.r_[np.arange(0, n, stride).astype(np.int64), n - 1])
