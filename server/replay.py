"""Runs that have ended, read back from storage: their view, and their stream as a replay.

A client that subscribes to an ended run gets what a live subscriber got, from the
record: ``hello``, the recorded series decimated to the run's frame rate and to the
history limit, and the final ``status``; then the subscription ends. The series is read a
range of rows at a time as the client takes the messages: a replay's memory does not grow
with the run.
"""

from __future__ import annotations

import asyncio
import logging
import sqlite3
from typing import Any

import numpy as np

from server.broker import RunBroker, Subscription
from server.model import EndCause, EventView, Progress, RunStatus, RunView, run_links, timestamp
from server.protocol import Message, StatusPayload, hello_message, status_message
from server.storage import Storage, damage_sentence, is_damage
from sim_core.sampling import even_indices, strided_indices

log = logging.getLogger("auv_ppc.runs")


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
        label=record.get("label"),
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


def replay_indices(n_rows: int, record_rate: float, frame_rate: float, history_rows: int) -> np.ndarray:
    """The rows a replay sends: the recorded rows decimated to the run's frame rate, then
    thinned to the history limit (sorted)."""
    idx = strided_indices(n_rows, record_rate / frame_rate)
    return idx[even_indices(len(idx), history_rows)]


def read_selected(
    storage: Storage, run_id: str, record_rate: float, idx: np.ndarray, pos: int, chunk_rows: int
) -> tuple[np.ndarray, int]:
    """The rows ``idx[pos:end]`` that lie in one range of at most ``chunk_rows`` rows from
    ``idx[pos]``, and ``end``: a sparse selection of a long run read a range at a time."""
    a = int(idx[pos])
    b = a + chunk_rows
    end = int(np.searchsorted(idx, b, side="left"))
    sel = idx[pos:end]
    rows = storage.read_rows(run_id, record_rate, a, int(sel[-1]) + 1)
    return rows[sel - a], end


def read_thinned(storage: Storage, run_id: str, record_rate: float, keep: int, chunk_rows: int) -> np.ndarray:
    """At most ``keep`` rows of a run's series, evenly spaced (:func:`thin_rows` of the
    whole series), read a range at a time: memory for ``keep`` rows, not for the run."""
    idx = even_indices(storage.series_length(run_id), keep)
    parts, pos = [], 0
    while pos < len(idx):
        rows, pos = read_selected(storage, run_id, record_rate, idx, pos, chunk_rows)
        parts.append(rows)
    return np.concatenate(parts) if parts else storage.read_rows(run_id, record_rate, 0, 0)


def replay(
    view: RunView,
    storage: Storage,
    broker: RunBroker,
    *,
    history_rows: int,
    chunk_rows: int,
    drop_after_s: float,
) -> tuple[Subscription, asyncio.Task[None]]:
    """A subscription replaying an ended run, and the task that streams it from storage.

    It gets ``hello`` at once; the task then reads the series a range of rows at a time,
    sends the rows a live subscriber would have got as history (the same frames messages)
    as the client takes them, and the final ``status``. It waits for the client rather than
    conflating; a client that takes nothing for ``drop_after_s`` is dropped. The
    subscription counts as one of the run's clients until it is closed.
    """
    sub = broker.replay_subscription(view.id)
    sub.put(hello_message(view))
    task = asyncio.create_task(_stream(view, sub, storage, broker, history_rows, chunk_rows, drop_after_s))
    return sub, task


async def _stream(
    view: RunView,
    sub: Subscription,
    storage: Storage,
    broker: RunBroker,
    history_rows: int,
    chunk_rows: int,
    drop_after_s: float,
) -> None:
    async def put(msg: Message) -> bool:
        try:
            await asyncio.wait_for(sub.wait_room(), drop_after_s)
        except TimeoutError:
            sub.drop(f"client too slow: took nothing for {drop_after_s:g} s")
            return False
        if sub.closed:
            return False
        sub.put(msg)
        return True

    try:
        record_rate = float(view.scenario["record_rate"])
        n = await asyncio.to_thread(storage.series_length, view.id)
        idx = replay_indices(n, record_rate, view.progress.frame_rate, history_rows)
        step = broker.history_message_rows
        buffered: list[np.ndarray] = []
        held, pos = 0, 0
        while pos < len(idx) or held:
            if pos < len(idx):
                rows, pos = await asyncio.to_thread(
                    read_selected, storage, view.id, record_rate, idx, pos, chunk_rows
                )
                buffered.append(rows)
                held += len(rows)
            while held >= step or (held and pos >= len(idx)):
                block = np.concatenate(buffered) if len(buffered) > 1 else buffered[0]
                part, rest = block[:step], block[step:]
                buffered, held = ([rest] if len(rest) else []), len(rest)
                (msg,) = broker.history_messages(view.id, part)
                if not await put(msg):
                    return
        final = StatusPayload(
            status=view.status,
            end_cause=view.end_cause,
            reason=view.reason,
            t=view.progress.t,
            metrics=view.metrics,
            final=True,
        )
        if await put(status_message(view.id, final)):
            sub.end()
    except sqlite3.Error as exc:  # the client is told what failed, not left waiting
        log.error("replay of run %s failed: %s", view.id, exc)
        if is_damage(exc):
            sub.fail(damage_sentence(storage.path, str(exc)))
        else:
            sub.fail(f"the run database is unavailable ({exc}); try again later")
    except Exception as exc:  # not storage's: the client is dropped, the log says why
        log.error("replay of run %s failed: %s", view.id, exc)
        sub.drop(f"the replay failed: {exc}")
