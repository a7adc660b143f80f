"""What a page has sent the server, so that a browser test's entry is known to have left it.

viser 1.1.1's client sends every input change and button click of a control panel through one
50 ms throttle that keeps only the newest message, whichever input it came from
(``client/src/WebsocketUtils.ts`` ``makeThrottledMessageSender``, one per
``GuiComponentContextProvider``). Two entries made within 50 ms of each other reach the server
as one: the earlier is lost, although the browser shows both. A person does not type into two
boxes within 50 ms; a test does, and so studies ran 3 x 3 instead of 2 x 2, and a full-rate read
kept its old start time. So every entry a test makes waits here until the browser has sent it.

The messages are read from the page's websocket as Playwright sees it (viser's socket lives in
a web worker; Playwright reports its frames): msgpack, as the client encodes them (msgpack comes
with viser).
"""

from __future__ import annotations

import time
import weakref
from typing import Any

import msgpack

#: the GUI updates each page has sent, in order: (uuid, value)
_SENT: weakref.WeakKeyDictionary[Any, list[tuple[str, Any]]] = weakref.WeakKeyDictionary()


def listen(page: Any) -> None:
    """Record the GUI updates ``page`` sends from now on (call before ``page.goto``)."""
    sent: list[tuple[str, Any]] = []
    _SENT[page] = sent

    def frame(payload: bytes | str) -> None:
        if not isinstance(payload, bytes):
            return
        try:
            msg = msgpack.unpackb(payload)
        except ValueError:
            return
        if not isinstance(msg, dict) or msg.get("type") != "GuiUpdateMessage":
            return
        updates = msg.get("updates", {})
        if "value" in updates:
            sent.append((msg["uuid"], updates["value"]))

    page.on("websocket", lambda ws: ws.on("framesent", frame))


def mark(page: Any) -> int:
    """How many updates ``page`` has sent so far (to wait for the ones after it)."""
    assert page in _SENT, "call listen(page) before the page opens (open_page does)"
    return len(_SENT[page])


def _same(sent: Any, value: Any) -> bool:
    """Whether an update that sent ``sent`` is the entry ``value`` (numbers as numbers; one
    entry of a vector input, which sends the whole vector)."""
    if isinstance(sent, list):
        return any(_same(s, value) for s in sent)
    if isinstance(value, bool) or isinstance(sent, bool):
        return sent is value
    if isinstance(sent, (int, float)) and isinstance(value, (str, int, float)):
        try:
            return float(value) == float(sent)
        except ValueError:
            return False
    return sent == value


def await_sent(
    page: Any, since: int, value: Any, what: str, timeout: float = 10.0, uuid: str | None = None
) -> None:
    """Wait until ``page`` has sent an update to ``value`` (of input ``uuid``, if given) after
    the ``since``-th.

    Polls with ``page.wait_for_timeout``: Playwright's sync API hands the page's events to
    Python only while a call into it runs."""
    deadline = time.monotonic() + timeout
    while not any(_same(v, value) and uuid in (None, u) for u, v in _SENT[page][since:]):
        if time.monotonic() > deadline:
            raise AssertionError(
                f"timed out after {timeout} s waiting for the browser to send {what} = {value!r};"
                f" it sent {_SENT[page][since:]!r}"
            )
        page.wait_for_timeout(20)


def enter(page: Any, box: Any, value: str, what: str = "an entry") -> None:
    """Type ``value`` into ``box``, press Enter, and wait until the browser has sent it."""
    since = mark(page)
    box.fill(value)
    box.press("Enter")
    await_sent(page, since, value, what)


def press(page: Any, button: Any, what: str = "a click") -> None:
    """Click a viser ``button`` and wait until the browser has sent the click (the button's
    element has its GUI id; a click is an update of its value to true)."""
    since = mark(page)
    uuid = button.get_attribute("id")
    button.click()
    await_sent(page, since, True, what, uuid=uuid)


def tick(page: Any, label: str, on: bool = True) -> None:
    """Tick (or untick) the checkbox labelled ``label`` and wait until the browser has sent it."""
    box = page.get_by_label(label)
    if box.is_checked() == on:
        return
    since = mark(page)
    box.set_checked(on)
    await_sent(page, since, on, label)
