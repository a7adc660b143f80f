"""The replay of stored runs: their history read once, a timeline to scrub, Play.

``stored_tracks`` reads the tracks of an ended run (or its compare pair) from storage;
``Replay`` holds them and draws them at the timeline's time into the tab's ``Canvas``. A drag
of the timeline fires an update per step: the newest position is drawn, at most
``UPDATE_HZ`` times a second. On the event loop only (see :mod:`web.bridge`).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence

import numpy as np

from server.model import RunView
from web.bridge import Bridge
from web.coalescer import Coalescer
from web.columns import COL
from web.live import UPDATE_HZ, Canvas, Track
from web.panels import PlotTabs
from web.runs import Runs
from web.writes import set_value

REPLAY_ROWS = 50_000  # a replay keeps at most this many rows (a 500 s run at 100 Hz)
REPLAY_MAX_SPEED = 100.0  # "as fast as possible" for a replay: 100 simulated s a second


async def stored_tracks(runs: Runs, group: Sequence[RunView]) -> list[Track]:
    """The tracks of ended runs (one, or a compare pair), read from storage: at most
    ``REPLAY_ROWS`` rows each, with their metrics and events."""
    tracks = []
    for r in group:
        stored, rows = await runs.series(r.id, keep=REPLAY_ROWS)
        track = Track(stored, owned=False)
        track.add(rows)  # already at most REPLAY_ROWS, read a range at a time
        track.metrics, track.final = stored.metrics, True
        track.events = [e.model_dump(mode="json") for e in stored.events]
        track.t = float(rows[-1, COL["t"]]) if len(rows) else 0.0
        tracks.append(track)
    return tracks


def hide_controls(tabs: PlotTabs) -> None:
    """No replay shown: the timeline and Play hidden, Play's label back."""
    tabs.timeline.visible = False
    tabs.play_btn.visible = False
    tabs.play_btn.label = "Play replay"


class Replay:
    def __init__(self, bridge: Bridge, canvas: Canvas, tabs: PlotTabs, tracks: list[Track]):
        self.canvas, self.tabs, self.tracks = canvas, tabs, tracks
        self.player: asyncio.Task[None] | None = None
        self.closed = False
        self._writing = False  # set while the replay itself moves the timeline's bounds
        self._ticks = Coalescer(bridge, 1.0 / UPDATE_HZ, lambda _: self.draw())

    @property
    def t_end(self) -> float:
        return max(t.t for t in self.tracks)

    def show(self, at: float | None = None) -> None:
        """The timeline and Play, and the state at ``at`` s (None, or past the end: the end)."""
        timeline = self.tabs.timeline
        self._writing = True
        try:
            timeline.max = max(self.t_end, 0.01)
            set_value(timeline, self.t_end if at is None else round(min(at, self.t_end), 2))
        finally:
            self._writing = False
        timeline.visible = True
        self.tabs.play_btn.visible = True
        self.draw()

    def close(self) -> None:
        """The tab shows something else: stop playing, hide the timeline."""
        self.closed = True
        if self.player is not None:
            self.player.cancel()
        hide_controls(self.tabs)

    def timeline_moved(self) -> None:
        if not self._writing and not self.closed:
            self._ticks.add()

    async def toggle_play(self, speed: float) -> None:
        """Play from the timeline's position at ``speed`` simulated s a second, or stop."""
        if self.player is not None:
            self.player.cancel()
            return
        timeline = self.tabs.timeline
        if timeline.value >= timeline.max - 1e-9:
            set_value(timeline, 0.0)  # at the end: play from the start
        self.player = asyncio.current_task()
        self.tabs.play_btn.label = "Pause replay"
        last = time.monotonic()
        try:
            while not self.closed and timeline.value < timeline.max:
                await asyncio.sleep(1.0 / UPDATE_HZ)
                now = time.monotonic()
                t = min(timeline.max, timeline.value + speed * (now - last))
                last = now
                set_value(timeline, round(t, 2))  # draws, through the timeline's callback
        except asyncio.CancelledError:
            pass
        finally:
            self.player = None
            if not self.closed:
                self.tabs.play_btn.label = "Play replay"

    def draw(self) -> None:
        """The state at the timeline's time: poses, trails to then, plots, funnel."""
        if self.closed or self._writing:
            return
        t_sel = float(self.tabs.timeline.value)
        scene = self.canvas.scene
        with self.canvas.client.atomic():
            cut = []
            for track in self.tracks:
                rows = track.rows
                i = int(np.searchsorted(rows[:, COL["t"]], t_sel, side="right"))
                part = rows[: max(1, i)]
                cut.append(part)
                scene.pose(track.law, part[-1])
                scene.replace_trail(track.law, part)
            self.canvas.show_state(
                cut[0], cut[1] if len(cut) > 1 else None, float(cut[0][-1, COL["t"]]), t_sel, self.tracks
            )
