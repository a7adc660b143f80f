"""The per-client queue: bounded, conflating, dropping a client that stays behind, and never
making the publisher or another client wait."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from server.broker import FrameHistory, RunBroker
from server.model import EventView
from server.protocol import (
    Message,
    MessageType,
    StatusPayload,
    event_message,
    frames_message,
    status_message,
)
from sim_core.simulate import COLUMNS


def _frames(t0: float, n: int = 1) -> Message:
    rows = np.zeros((n, len(COLUMNS)))
    rows[:, 0] = t0 + np.arange(n) / 30.0
    return frames_message("r", rows, produced=time.time(), t_sim=float(rows[-1, 0]))


def _broker(**kw) -> RunBroker:
    args = dict(queue_size=8, keep_rows=4, drop_after_s=60.0, history_rows=100, history_message_rows=10)
    args.update(kw)
    return RunBroker(**args)


@pytest.mark.timeout(30)
def test_a_stalled_client_gets_conflated_frames_and_keeps_events_in_order():
    async def main():
        b = _broker()
        b.open("r")
        stalled = b.subscribe("r", [])
        fast = b.subscribe("r", [])
        fast_rows = []
        for k in range(200):
            b.publish("r", _frames(k / 30.0))
            if k == 100:
                b.publish("r", event_message("r", EventView(t=100 / 30, type="pause")))
            # the fast client keeps up
            while fast.pending():
                m = await fast.get()
                if m.is_frames:
                    fast_rows.extend(m.rows[:, 0])
        # the publisher never waited; the stalled queue stayed bounded
        assert stalled.pending() <= stalled.maxsize
        msgs = []
        while stalled.pending():
            msgs.append(await stalled.get())
        kinds = [m.type for m in msgs]
        assert kinds.count("event") == 1  # events are never conflated away
        i = kinds.index("event")
        t = [m.rows[:, 0] for m in msgs if m.is_frames]
        before = np.concatenate([m.rows[:, 0] for m in msgs[:i] if m.is_frames])
        after = np.concatenate([m.rows[:, 0] for m in msgs[i + 1 :] if m.is_frames])
        assert before.max() <= 100 / 30 < after.min()  # frames stay on their side of the event
        newest = np.concatenate(t).max()
        assert newest == pytest.approx(199 / 30)  # the latest state always survives
        assert sum(m.conflated for m in msgs if m.is_frames) > 0
        assert stalled.conflations > 0 and stalled.dropped is None
        # the fast client got every row, in order
        assert fast_rows == pytest.approx([k / 30 for k in range(200)])
        assert fast.conflations == 0

    asyncio.run(main())


@pytest.mark.timeout(30)
def test_a_client_that_stays_behind_is_dropped_and_the_others_go_on():
    async def main():
        b = _broker(drop_after_s=0.05)
        b.open("r")
        stalled = b.subscribe("r", [])
        fast = b.subscribe("r", [])
        deadline = time.monotonic() + 10
        k = 0
        while stalled.dropped is None and time.monotonic() < deadline:
            b.publish("r", _frames(k / 30.0))
            k += 1
            while fast.pending():
                await fast.get()
            await asyncio.sleep(0.001)  # let wall time pass (the drop is by time behind)
        assert stalled.dropped and "too slow" in stalled.dropped
        assert stalled.dropped_event.is_set()
        assert await stalled.get() is None
        assert b.clients("r") == 1  # the dropped one left the channel
        b.publish("r", _frames(k / 30.0))
        assert (await fast.get()).rows[0, 0] == pytest.approx(k / 30.0)

    asyncio.run(main())


@pytest.mark.timeout(30)
def test_a_client_that_catches_up_is_not_dropped():
    async def main():
        b = _broker(drop_after_s=0.05, queue_size=4)
        b.open("r")
        sub = b.subscribe("r", [])
        for burst in range(5):
            for k in range(20):  # a burst: conflated
                b.publish("r", _frames(burst + k / 30.0))
            while sub.pending():  # then it drains its queue: caught up
                await sub.get()
            await asyncio.sleep(0.06)
        assert sub.conflations > 0 and sub.dropped is None

    asyncio.run(main())


@pytest.mark.timeout(30)
def test_late_joiner_gets_hello_then_history_then_live_and_the_end():
    async def main():
        b = _broker(history_rows=50, history_message_rows=20)
        b.open("r")
        for k in range(300):
            b.publish("r", _frames(k / 30.0))
        sub = b.subscribe("r", [Message(MessageType.HELLO, "r")])
        b.publish("r", _frames(300 / 30.0))
        b.publish("r", status_message("r", StatusPayload(status="finished", t=0.0, final=True)))
        b.close("r")
        msgs = [m async for m in sub]
        assert msgs[0].type == "hello"
        hist = [m for m in msgs if m.is_frames and m.history]
        assert 1 <= len(hist) <= 3 and all(len(m.rows) <= 20 for m in hist)
        rows = np.concatenate([m.rows for m in hist])
        assert len(rows) <= 50 and rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(299 / 30)
        assert np.all(np.diff(rows[:, 0]) > 0)
        live = [m for m in msgs if m.is_frames and not m.history]
        assert len(live) == 1 and live[0].rows[0, 0] == pytest.approx(10.0)
        assert msgs[-1].type == "status" and msgs[-1].final

    asyncio.run(main())


def test_frame_history_memory_is_bounded_and_keeps_the_newest_row():
    h = FrameHistory(capacity=64)
    for k in range(10_000):
        row = np.zeros((1, len(COLUMNS)))
        row[0, 0] = k
        h.append(row)
    assert h.n <= 64
    snap = h.snapshot(1000)
    assert snap[0, 0] == 0 and snap[-1, 0] == 9999
    assert np.all(np.diff(snap[:, 0]) > 0)
    # evenly thinned: the gaps are all the same stride, except to the newest row
    gaps = np.diff(snap[:-1, 0])
    assert len(set(gaps.tolist())) == 1


def test_one_encoding_is_shared_and_each_connection_has_its_seq():
    m = _frames(0.0, 3)
    a, b = m.encode(0), m.encode(7)
    import json

    da, db = json.loads(a), json.loads(b)
    assert da["seq"] == 0 and db["seq"] == 7
    da.pop("seq"), db.pop("seq")
    assert da == db and da["type"] == "frames" and da["rows"] == 3
    assert list(da["data"]) == list(COLUMNS)
    # non-finite numbers become null (JSON has no NaN)
    rows = np.full((1, len(COLUMNS)), np.nan)
    d = json.loads(frames_message("r", rows, produced=None, t_sim=None).encode(1))
    assert d["data"]["x"] == [None]
