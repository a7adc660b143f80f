"""The gain coalescer: changes that come in a burst go on as one.

Dragging a slider fires an update per step. ``Coalescer`` collects the changes of the next
``delay_s`` seconds after the first one and hands them, merged (a later value of a key wins),
to ``flush`` once: one ``set_gains`` per drag burst keeps a run's event log (bounded per run)
readable and the worker's control pipe quiet. The replay timeline uses one too (a drag draws
its newest position, at most once per ``delay_s``).

On the event loop only (see :mod:`web.bridge`): no locks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from web.bridge import Bridge


class Coalescer:
    def __init__(self, bridge: Bridge, delay_s: float, flush: Callable[[dict[str, Any]], None]):
        self.bridge = bridge
        self.delay_s = delay_s
        self._flush = flush
        self._pending: dict[str, Any] = {}
        self._scheduled = False

    @property
    def pending(self) -> dict[str, Any]:
        """The changes waiting for the flush (a copy)."""
        return dict(self._pending)

    def add(self, changes: dict[str, Any] | None = None) -> None:
        """Merge ``changes`` into the pending ones; the first of a burst starts the timer."""
        self._pending.update(changes or {})
        if self._scheduled:
            return
        self._scheduled = True
        self.bridge.later(self.delay_s, self.flush)

    def flush(self) -> None:
        """Hand the pending changes on now (the timer calls this)."""
        changes, self._pending, self._scheduled = self._pending, {}, False
        self._flush(changes)
