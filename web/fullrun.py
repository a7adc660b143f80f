"""A window of a run at its full recorded rate, read from storage (the plots' "full rate").

The rows a tab receives are thinned (for streaming, for slow clients, for replays), so the
~100 Hz chatter of the inputs shows aliased in them. The run service stores every recorded
row as it comes (live runs too), so a chosen window t0..t1 is read back here, a row range at
a time, at most ``max_rows`` of it.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np

from server.service import RunService
from web.signals import window_rows

#: rows of a full-rate window at most (200 s at 100 Hz): a longer window is cut at its start
MAX_WINDOW_ROWS = 20_000


@dataclass(frozen=True)
class Window:
    """Rows ``start .. stop`` of a run as stored, and what of the asked window they hold."""

    rows: np.ndarray  # (n, len(COLUMNS)) float64, t exact
    record_rate: float  # Hz
    cut: bool  # the window was longer than the rows allowed: its end is shown
    limit: int = MAX_WINDOW_ROWS  # rows a window holds at most

    def caption(self) -> str:
        n = len(self.rows)
        if not n:
            return "_No stored rows in that window yet._"
        t = self.rows[:, 0]
        text = f"**{n:,} rows** at the full {self.record_rate:g} Hz, t = {t[0]:.2f} .. {t[-1]:.2f} s"
        text += ", from storage"
        if self.cut:
            text += f" (the window's last {n:,} rows: at most {self.limit:,})"
        return text + "."


async def read_window(
    service: RunService, run_id: str, t0: float, t1: float, max_rows: int = MAX_WINDOW_ROWS
) -> Window:
    """Run ``run_id``'s stored rows from ``t0`` to ``t1`` (s), every one (NotFound: unknown run)."""
    run = await service.get(run_id)
    rate = float(run.scenario["record_rate"])
    storage = service.storage
    n = await asyncio.to_thread(storage.series_length, run_id)
    start, stop = window_rows(t0, t1, rate, n)
    cut = stop - start > max_rows
    start = max(start, stop - max_rows)
    rows = await asyncio.to_thread(storage.read_rows, run_id, rate, start, stop)
    # rows never stored (a gap) read as NaN after t: drop them, they are not data
    rows = rows[np.isfinite(rows[:, 1:]).any(axis=1)] if len(rows) else rows
    return Window(rows, rate, cut, max_rows)
