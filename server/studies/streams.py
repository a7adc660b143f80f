"""What a study's or a tune's stream says, and the bounded queue of one watcher.

Every message is a frozen dataclass, defined here once and used by the websocket
(:mod:`server.api.studies`, which sends ``msg.wire()`` as JSON text) and the dashboard (which
reads the fields). In the order a watcher gets them:

* :class:`Hello`: the view now (a :class:`StudyView` or a :class:`TuneView`);
* :class:`SampleStored`: a study's sample was stored (its values, its key KPIs, the count);
* :class:`TrialDone`: a tune's trial ended (:class:`TrialView`: the best so far with it);
* :class:`Final`: the job has ended (its view then); nothing follows;
* :class:`StreamError`: a refused client message, at any point (the stream goes on).

The wire form of each is the JSON the websocket has always sent: ``{"type": ..., ...}``
with the view's fields at the top level of ``hello`` and ``status``.

Threading: a :class:`JobSubscription` is used from the event loop only (a job's thread
hands its messages to the loop, :mod:`server.studies.jobs`).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

from server.studies.views import StudyView, TrialView, TuneView

#: the KPIs a stream's sample message carries (the rest are in the results)
STREAM_KPIS = ("status", "end_cause", "held", "min_funnel_margin", "iae_norm", "t_end")
#: how far (messages) a stream's subscriber may fall behind, per ws_queue_messages
QUEUE_FACTOR = 16


@dataclass(frozen=True)
class Hello:
    """The stream's first message: the job's view as the watcher subscribed."""

    view: StudyView | TuneView

    def wire(self) -> dict[str, Any]:
        return {"type": "hello", **self.view.model_dump(mode="json")}


@dataclass(frozen=True)
class SampleStored:
    """A study's sample was stored: ``stored`` of ``total`` now."""

    study_id: str
    index: int
    values: dict[str, Any]  # the sample's value of each axis (and drawn seed), by column
    kpis: dict[str, Any]  # the KPIs of STREAM_KPIS, by name
    stored: int
    total: int

    def wire(self) -> dict[str, Any]:
        return {
            "type": "sample",
            "study_id": self.study_id,
            "index": self.index,
            "values": self.values,
            "kpis": self.kpis,
            "stored": self.stored,
            "total": self.total,
        }


@dataclass(frozen=True)
class TrialDone:
    """A tune's trial ended."""

    tune_id: str
    trial: TrialView

    def wire(self) -> dict[str, Any]:
        return {"type": "trial", "tune_id": self.tune_id, **self.trial.model_dump(mode="json")}


@dataclass(frozen=True)
class Final:
    """The job has ended: its view then, or (``view`` None: it could not be read) the error."""

    id: str
    view: StudyView | TuneView | None
    error: str | None = None

    def wire(self) -> dict[str, Any]:
        if self.view is not None:
            return {"type": "status", "final": True, **self.view.model_dump(mode="json")}
        return {"type": "status", "final": True, "id": self.id, "status": "failed", "error": self.error}


@dataclass(frozen=True)
class StreamError:
    """A client's message was refused: ``id`` (the study's or tune's), ``code``, ``message``
    and ``errors`` (details, maybe none)."""

    id: str
    code: str
    message: str
    errors: tuple[str, ...] = ()

    def wire(self) -> dict[str, Any]:
        return {
            "type": "error",
            "id": self.id,
            "code": self.code,
            "message": self.message,
            "errors": list(self.errors),
        }


#: what a subscription delivers after the hello
StreamMessage = SampleStored | TrialDone | Final | StreamError


class JobSubscription:
    """One watcher's bounded queue of stream messages; ``None`` ends it. Used from the event
    loop only. A watcher more than ``limit`` messages behind is dropped (``dropped`` says so:
    it can read the rest from the results)."""

    def __init__(self, limit: int):
        self.limit = limit
        self.queue: asyncio.Queue[StreamMessage | None] = asyncio.Queue()
        self.dropped: str | None = None
        self.closed = False

    def put(self, msg: StreamMessage) -> None:
        if self.closed:
            return
        if self.queue.qsize() >= self.limit:
            self.dropped = (
                f"this client fell {self.limit} messages behind the stream; read the results instead"
            )
            self.end()
            return
        self.queue.put_nowait(msg)

    def end(self) -> None:
        if not self.closed:
            self.closed = True
            self.queue.put_nowait(None)

    async def get(self) -> StreamMessage | None:
        return await self.queue.get()
