"""The tab's own writes to its inputs, told apart from a person's.

viser runs an input's update callbacks for every assignment to its value, the tab's own too,
at once and in the assigning thread (``web.bridge``). ``OwnWrites`` is the flag a tab raises
around its own writes (a preset loaded, a refused entry put back, the demo's pacing of the
Speed box) so that those callbacks leave them alone. ``set_value`` is the one place the
dashboard assigns an input's value.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TypeVar

import viser

T = TypeVar("T")


def set_value(handle: viser.GuiInputHandle[T], value: T) -> None:
    """``handle.value = value``, which viser documents and which works, typed: mypy reads
    the assignment as one to a read-only property (see the ignore)."""
    # viser 1.1: _GuiInputHandle.value's setter is defined after another method, not
    # straight after its getter, so mypy sees the property of every input as read-only
    handle.value = value  # type: ignore[misc]  # viser 1.1: the setter mypy does not see


class OwnWrites:
    """Whether a write of the tab's own is under way (``active``): the inputs' callbacks
    ignore what the tab writes inside :meth:`held` or with :meth:`write`."""

    def __init__(self) -> None:
        self.active = False

    @contextmanager
    def held(self) -> Iterator[None]:
        """The writes inside are the tab's (nested: the outer one's flag is kept)."""
        was, self.active = self.active, True
        try:
            yield
        finally:
            self.active = was

    def write(self, handle: viser.GuiInputHandle[T], value: T) -> None:
        """Set an input as the tab (not the person): its callback ignores it."""
        with self.held():
            set_value(handle, value)
