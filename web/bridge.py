"""The bridge between viser's threads and the service's event loop, and the dashboard's one
locking policy.

**Policy: a tab's state lives on the event loop.** Everything a tab holds (its
``web.session.Session``, its ``LiveView``, ``Replay`` and ``Coalescer``, and every viser
handle they write) is read and changed only on the service's asyncio event loop, the loop
the run service lives on. viser runs GUI callbacks on its own thread pool; such a callback
does nothing itself but hand its work to the loop, through :meth:`Bridge.call` (a function)
or :meth:`Bridge.spawn` (a coroutine). Timers are the loop's (:meth:`Bridge.later`).

A callback that viser runs because our own code assigned a handle's value (viser calls the
update callbacks of an assignment at once, in the assigning thread) is already on the loop:
:meth:`Bridge.call` runs it there and then, so a flag our code sets around the assignment
(e.g. "these are my own writes, not the user's") is still seen by it.

With one thread changing the state there are no locks in ``web/``: none is needed, and a
second mechanism would only invite the question which one guards what.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Coroutine
from concurrent.futures import Future
from typing import Any

log = logging.getLogger("auv_ppc.web")


def _detail(exc: BaseException) -> str:
    """What a failed action says to the user (a service error's ``detail``, else the text)."""
    return str(getattr(exc, "detail", None) or exc)


class Bridge:
    """Hands work from any thread to ``loop``; ``on_error`` hears of what failed there (on
    the loop), in words."""

    def __init__(self, loop: asyncio.AbstractEventLoop, on_error: Callable[[str], None] | None = None):
        self.loop = loop
        self.on_error = on_error

    def on_loop(self) -> bool:
        """Whether the caller runs on the bridge's event loop."""
        try:
            return asyncio.get_running_loop() is self.loop
        except RuntimeError:  # no loop running in this thread: a viser thread
            return False

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on the loop: at once if already there, else as soon as it can."""
        if self.on_loop():
            self._guarded(fn, args)
        else:
            self.loop.call_soon_threadsafe(self._guarded, fn, args)

    def handler(self, fn: Callable[[], Any]) -> Callable[[Any], None]:
        """A viser callback (it gets the event, ignored) that runs ``fn()`` on the loop."""
        return lambda _event: self.call(fn)

    def spawn(self, coro: Coroutine[Any, Any, Any]) -> None:
        """Run ``coro`` as a task on the loop (from any thread); its failure is reported."""
        if self.on_loop():
            self.loop.create_task(coro).add_done_callback(self._report)
        else:
            asyncio.run_coroutine_threadsafe(coro, self.loop).add_done_callback(
                lambda f: self.call(self._report, f)
            )

    def later(self, delay_s: float, fn: Callable[[], Any]) -> None:
        """Run ``fn()`` on the loop in ``delay_s`` seconds (from any thread)."""
        if self.on_loop():
            self.loop.call_later(delay_s, self._guarded, fn, ())
        else:
            self.loop.call_soon_threadsafe(self.loop.call_later, delay_s, self._guarded, fn, ())

    def _guarded(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        try:
            fn(*args)
        except Exception as exc:
            log.warning("dashboard callback %s failed: %r", getattr(fn, "__name__", fn), exc)
            self._say(exc)

    def _report(self, fut: asyncio.Future[Any] | Future[Any]) -> None:
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is not None:
            log.warning("dashboard action failed: %r", exc)
            self._say(exc)

    def _say(self, exc: BaseException) -> None:
        if self.on_error is not None:
            try:
                self.on_error(f"**Error:** {_detail(exc)}")
            except Exception:  # the tab has gone: its handles refuse
                log.debug("dashboard: could not report an error", exc_info=True)
