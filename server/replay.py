"""Runs that have ended, read back from storage: their view, and their stream as a replay.

A client that subscribes to an ended run gets what a live subscriber got, from the
record: ``hello``, the recorded series decimated to the run's frame rate and to the
history limit, and the final ``status``; then the subscription ends.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.broker import RunBroker, Subscription
from server.model import EndCause, EventView, Progress, RunStatus, RunView, run_links, timestamp
from server.protocol import StatusPayload, hello_message, status_message
from sim_core.sampling import strided_indices, thin_rows


def stored_view(record: dict[str, Any], members: list[str]) -> RunView:
    """The view of a run from its stored record (``Storage.get_run``) and its group."""
    sc = record["scenario"]
    duration = float(sc.get("duration") or 0.0)
    t = float(record.get("t_end") or 0.0)
    opts = record.get("options") or {}
    status = RunStatus(record["status"])
    cause = record.get("end_cause")
    return RunView(
        id=record["id"],
        status=status,
        end_cause=EndCause(cause) if cause else None,
        reason=record.get("reason"),
        created=timestamp(record["created"]),
        started=timestamp(record.get("started")),
        finished=timestamp(record.get("finished")),
        name=sc.get("name", ""),
        law=(sc.get("controller") or {}).get("law", "ppc"),
        group=record.get("group"),
        group_members=members if record.get("group") else [],
        scenario=sc,
        metrics=record.get("metrics"),
        progress=Progress(
            t=t,
            duration=duration,
            fraction=min(1.0, max(0.0, t / duration)) if duration else 0.0,
            rows=int(record.get("rows") or 0),
            speed=opts.get("speed", 1.0),
            frame_rate=opts.get("frame_rate", 30.0),
            paused=status == RunStatus.PAUSED,
            clients=0,
        ),
        events=[EventView.model_validate(e) for e in record.get("events") or []],
        links=run_links(record["id"]),
    )


def replay(view: RunView, rows: np.ndarray, broker: RunBroker, history_rows: int) -> Subscription:
    """A finished subscription holding an ended run's whole stream."""
    record_rate = float(view.scenario["record_rate"])
    rows = rows[strided_indices(len(rows), record_rate / view.progress.frame_rate)]
    msgs = [hello_message(view)]
    msgs += broker.history_messages(view.id, thin_rows(rows, history_rows))
    msgs.append(
        status_message(
            view.id,
            StatusPayload(
                status=view.status,
                end_cause=view.end_cause,
                reason=view.reason,
                t=view.progress.t,
                metrics=view.metrics,
                final=True,
            ),
        )
    )
    sub = broker.new_subscription(view.id)
    sub.maxsize = max(sub.maxsize, len(msgs) + 1)
    for m in msgs:
        sub.put(m)
    sub.end()
    return sub
