"""Whether a new tab starts in demo mode: the cookies GET / sets, and the rule that reads
them (an explicit ``?demo=`` choice, else the first visit only). Tested alone
(tests/web/test_view.py); ``web.app`` sets and reads the cookies.
"""

from __future__ import annotations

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


def demo_on(visits_cookie: str | None, demo_cookie: str | None, default: str = "first-visit") -> bool:
    """Whether a new tab starts in demo mode: an explicit ?demo= choice, else the server's
    ``default`` (``Settings.demo_mode``): "always", "never", or "first-visit", on the first
    visit only. The websocket of a tab carries the count its page load stored, so the first
    visit's tab sees 1 (and a browser that keeps no cookies sees none: demo mode too)."""
    if demo_cookie in ("0", "1"):
        return demo_cookie == "1"
    if default in ("always", "never"):
        return default == "always"
    return _visits(visits_cookie) <= 1
