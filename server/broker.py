"""Fan-out of a run's messages to its subscribers, each with one bounded, conflating queue.

The broker lives on the server's event loop and never waits for a subscriber: publishing
puts one shared :class:`~server.protocol.Message` into every subscriber's queue and returns.
Everything here runs on the event loop; nothing is shared with other threads.
A subscriber whose queue is full gets its pending frames conflated (merged and thinned to
the newest state); one that stays behind longer than ``drop_after_s`` is dropped. Events and
status messages are never conflated away.

In-process use (the viser dashboard consumes the same broker)::

    sub = await service.subscribe(run_id)    # hello + history first, then live messages
    async for msg in sub:                    # server.protocol.Message
        msg.type, msg.payload                # frames: msg.frame_rows
    sub.close()
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from server.protocol import Message, frames_message, merge_frames
from sim_core.sampling import thin_rows
from sim_core.simulate import COLUMNS


class Subscription:
    """One consumer of one run: a bounded queue drained by exactly one task.

    ``get()`` returns the next message, or None once the run has ended and everything was
    delivered (or the subscription was dropped or closed; ``dropped`` then says why).
    """

    def __init__(
        self,
        run_id: str,
        *,
        maxsize: int,
        keep_rows: int,
        drop_after_s: float,
        on_close: Callable[[Subscription], None] | None = None,
    ):
        self.run_id = run_id
        self.maxsize = maxsize
        self.keep_rows = keep_rows
        self.drop_after_s = drop_after_s
        self._q: deque[Message] = deque()
        self._wake = asyncio.Event()
        self._room = asyncio.Event()  # set when the queue drains below maxsize (or it closes)
        self._ended = False  # no more messages will be put
        self.closed = False
        self.dropped: str | None = None
        #: set when its replay could not be read from storage: the client gets an error
        #: naming the problem, then close code 1011 (not a slow client's 1013)
        self.failed: str | None = None
        self.dropped_event = asyncio.Event()
        self.behind_since: float | None = None
        self.conflations = 0
        self.rows_missed = 0
        self._on_close = on_close

    # --- producer side (the broker) --------------------------------------------------

    def put(self, msg: Message) -> None:
        if self.closed or self._ended:
            return
        if len(self._q) >= self.maxsize:
            self._conflate()
            now = time.monotonic()
            if self.behind_since is None:
                self.behind_since = now
            elif now - self.behind_since > self.drop_after_s:
                self.drop(f"client too slow: behind for more than {self.drop_after_s:g} s")
                return
            if len(self._q) >= self.maxsize and msg.is_frames:
                # nothing left to merge but frames still arrive: merge into the last one
                if self._q and self._q[-1].is_frames:
                    self._q[-1] = merge_frames([self._q[-1], msg], self.keep_rows)
                    self.rows_missed += len(msg.frame_rows)
                    self._wake.set()
                    return
            if len(self._q) >= 2 * self.maxsize:  # full of events/status: hopeless
                self.drop("client too slow: its queue is full")
                return
        self._q.append(msg)
        if msg.final:
            self._ended = True
        self._wake.set()

    def _conflate(self) -> None:
        """Merge every run of consecutive frames messages in the queue into one."""
        out: deque[Message] = deque()
        run: list[Message] = []
        for m in self._q:
            if m.is_frames:
                run.append(m)
                continue
            if run:
                out.append(self._merge(run))
                run = []
            out.append(m)
        if run:
            out.append(self._merge(run))
        self._q = out
        self.conflations += 1

    def _merge(self, run: list[Message]) -> Message:
        if len(run) == 1 and len(run[0].frame_rows) <= self.keep_rows:
            return run[0]
        merged = merge_frames(run, self.keep_rows)
        self.rows_missed += sum(len(m.frame_rows) for m in run) - len(merged.frame_rows)
        return merged

    def end(self) -> None:
        """No more messages (the run's channel closed); pending ones are still delivered."""
        self._ended = True
        self._wake.set()

    def drop(self, reason: str) -> None:
        self.dropped = reason
        self.dropped_event.set()
        self.close()

    def fail(self, message: str) -> None:
        """The stream cannot go on because storage failed; ``message`` is for the client."""
        self.failed = message
        self.dropped_event.set()
        self.close()

    # --- consumer side -----------------------------------------------------------------

    async def get(self) -> Message | None:
        while not self._q:
            if self.closed or self._ended:
                self.close()  # delivered to the end: it no longer counts as a client
                return None
            self._wake.clear()
            await self._wake.wait()
        if self.closed:
            return None
        msg = self._q.popleft()
        if not self._q:
            self.behind_since = None
        if len(self._q) < self.maxsize:
            self._room.set()
        return msg

    async def wait_room(self) -> None:
        """Until the queue has room for one more message (or the subscription closed): a
        producer that can wait (a replay) uses it instead of having frames conflated."""
        while len(self._q) >= self.maxsize and not self.closed:
            self._room.clear()
            await self._room.wait()

    def __aiter__(self):
        return self

    async def __anext__(self) -> Message:
        msg = await self.get()
        if msg is None:
            raise StopAsyncIteration
        return msg

    def pending(self) -> int:
        return len(self._q)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._q.clear()
        self._wake.set()
        self._room.set()
        if self._on_close is not None:
            self._on_close(self)


class FrameHistory:
    """The frames of a live run so far, bounded: when full, every other row is dropped.

    Holds at most ``capacity`` rows at any time (memory bounded by the capacity, not by the
    run's length); a late joiner gets them decimated to ``history_rows``.
    """

    def __init__(self, capacity: int = 8192):
        self.capacity = capacity
        self._rows = np.empty((capacity, len(COLUMNS)))
        self.n = 0
        self.stride = 1  # keep every stride-th incoming row
        self._seen = 0
        self.last: np.ndarray | None = None  # the newest row, always part of a snapshot

    def append(self, rows: np.ndarray) -> None:
        n = len(rows)
        if n == 0:
            return
        self.last = rows[-1].copy()
        seen = np.arange(self._seen, self._seen + n)
        self._seen += n
        mask = seen % self.stride == 0
        rows, seen = rows[mask], seen[mask]
        while len(rows):
            if self.n == self.capacity:  # full: keep every other row, halve the rate
                kept = self._rows[0 : self.n : 2].copy()
                self.n = len(kept)
                self._rows[: self.n] = kept
                self.stride *= 2
                mask = seen % self.stride == 0
                rows, seen = rows[mask], seen[mask]
                continue
            k = min(len(rows), self.capacity - self.n)
            self._rows[self.n : self.n + k] = rows[:k]
            self.n += k
            rows, seen = rows[k:], seen[k:]

    def snapshot(self, keep: int) -> np.ndarray:
        rows = self._rows[: self.n]
        last = self.last
        if last is not None and (self.n == 0 or rows[-1, 0] != last[0]):
            rows = np.vstack([rows, last[None, :]])
        return thin_rows(rows, keep).copy()


class Channel:
    """The live side of one run: its subscribers and its frame history."""

    def __init__(self, run_id: str):
        self.run_id = run_id
        self.subscribers: set[Subscription] = set()
        self.history = FrameHistory()
        self.closed = False


class RunBroker:
    """Channels of the live runs; publishing never blocks on a subscriber."""

    def __init__(
        self,
        *,
        queue_size: int,
        keep_rows: int,
        drop_after_s: float,
        history_rows: int,
        history_message_rows: int,
    ):
        self.queue_size = queue_size
        self.keep_rows = keep_rows
        self.drop_after_s = drop_after_s
        self.history_rows = history_rows
        self.history_message_rows = history_message_rows
        self._channels: dict[str, Channel] = {}
        self._replays: dict[str, int] = {}  # run id -> replays of it streaming now

    def open(self, run_id: str) -> Channel:
        ch = self._channels.get(run_id)
        if ch is None:
            ch = self._channels[run_id] = Channel(run_id)
        return ch

    def channel(self, run_id: str) -> Channel | None:
        return self._channels.get(run_id)

    def clients(self, run_id: str) -> int:
        """Subscribers of a run: watching it live, or replaying it from storage."""
        ch = self._channels.get(run_id)
        return (len(ch.subscribers) if ch else 0) + self._replays.get(run_id, 0)

    def replay_subscription(self, run_id: str) -> Subscription:
        """A subscription for a replay of an ended run; it counts in :meth:`clients` until
        it is closed."""
        self._replays[run_id] = self._replays.get(run_id, 0) + 1

        def closed(_: Subscription) -> None:
            left = self._replays.get(run_id, 1) - 1
            if left > 0:
                self._replays[run_id] = left
            else:
                self._replays.pop(run_id, None)

        return self.new_subscription(run_id, on_close=closed)

    def new_subscription(self, run_id: str, on_close=None) -> Subscription:
        return Subscription(
            run_id,
            maxsize=self.queue_size,
            keep_rows=self.keep_rows,
            drop_after_s=self.drop_after_s,
            on_close=on_close,
        )

    def subscribe(self, run_id: str, first: list[Message]) -> Subscription:
        """A subscription that gets ``first`` (e.g. hello), the history, then live messages.

        Synchronous on purpose: nothing published can slip between the history snapshot and
        the registration.
        """
        ch = self._channels[run_id]
        sub = self.new_subscription(run_id, on_close=lambda s: ch.subscribers.discard(s))
        for m in first:
            sub.put(m)
        for m in self.history_messages(run_id, ch.history.snapshot(self.history_rows)):
            sub.put(m)
        ch.subscribers.add(sub)
        return sub

    def history_messages(self, run_id: str, rows: np.ndarray) -> list[Message]:
        step = self.history_message_rows
        out = []
        for i in range(0, len(rows), step):
            part = rows[i : i + step]
            out.append(frames_message(run_id, part, produced=None, t_sim=float(part[-1, 0]), history=True))
        return out

    def publish(self, run_id: str, msg: Message) -> None:
        ch = self._channels.get(run_id)
        if ch is None or ch.closed:
            return
        if msg.is_frames:
            ch.history.append(msg.frame_rows)
        for sub in list(ch.subscribers):
            sub.put(msg)

    def close(self, run_id: str) -> None:
        """The run ended: subscribers get what is queued, then None."""
        ch = self._channels.pop(run_id, None)
        if ch is None:
            return
        ch.closed = True
        for sub in list(ch.subscribers):
            sub.end()
