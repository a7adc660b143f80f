"""No token in a log line: a filter that blanks every ``...token=`` value of a URL's query.

The server's token, the admin's and a run's control token travel in start URLs
(``/?token=``) and websocket URLs (``?run_token=``), and uvicorn's access log and its
websocket lines print the path with its query. :class:`RedactTokens` rewrites each record's
message before any handler sees it: ``token=abc`` becomes ``token=[redacted]``. It is
installed on uvicorn's loggers and the service's own (``auv_ppc``), and on their handlers
and the root logger's, as uvicorn (``auv-ppc serve``) or whoever embeds the app set them up.
"""

from __future__ import annotations

import logging
import re

#: a query parameter whose name ends in "token" (token, run_token, admin_token, ...), or a
#: bearer credential, up to the next separator
_SECRET = re.compile(r"(?i)((?:[\w.-]*token)=|bearer\s+)[^&\s\"'<>]+")
REDACTED = "[redacted]"
LOGGERS = ("uvicorn.access", "uvicorn.error", "uvicorn", "auv_ppc")


def redact(text: str) -> str:
    return _SECRET.sub(lambda m: m[1] + REDACTED, text)


class RedactTokens(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        try:
            message = record.getMessage()
        except Exception:  # a record that cannot format: leave it to the handler's error path
            return True
        clean = redact(message)
        if clean != message:
            record.msg, record.args = clean, None
        return True


_FILTER = RedactTokens()


def install() -> None:
    """Put the filter on the loggers that may print a URL and on every handler they and the
    root logger have now (a record a child logger such as ``auv_ppc.runs`` passes up meets
    its parents' handlers, not their filters). Once each; safe to call again."""
    targets: list[logging.Filterer] = []
    for name in LOGGERS:
        logger = logging.getLogger(name)
        targets += [logger, *logger.handlers]
    targets += logging.getLogger().handlers
    for t in targets:
        if _FILTER not in t.filters:
            t.addFilter(_FILTER)
