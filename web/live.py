"""The live view of a tab: following runs, consuming their frames, drawing them.

``Canvas`` is what a tab draws into (the scene, the plots, the time and progress boxes),
shared by the live view and the replay (``web.replay``). ``LiveView`` follows the tab's runs:
one consumer task per run reads its subscription, keeps its rows in a ``Track`` and draws at
most ``UPDATE_HZ`` times a second, less often when so many tabs draw that together they
would take more than ``DRAW_SHARE`` of a core, or while the loop answers late (``DrawBudget``).
On the event loop only (see :mod:`web.bridge`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import viser

from server.broker import Subscription
from server.model import EndCause, RunLinks, RunStatus, RunView
from server.protocol import EventPayload, HelloPayload, StatusPayload
from sim_core.scenario import Scenario
from web import controls, signals
from web.columns import COL
from web.panels import RunPanel
from web.plots import PlotPanel
from web.runs import Runs
from web.scene import SceneView
from web.writes import set_value

log = logging.getLogger("auv_ppc.web")

UPDATE_HZ = 10.0
#: the share of a core that all the tabs' draws together may take (they run on the server's
#: event loop, which also serves every request): a full room draws each tab less often
DRAW_SHARE = 0.5
#: the loop's watch: a tick every TICK_S; one that comes more than LATE_S late says the loop
#: is behind (a click waits that long for its turn), and the tabs draw BACK_OFF times less
#: often; an on-time tick gives back 1/RECOVER of it; never less often than MAX_SLOWER times
TICK_S = 0.1
LATE_S = 0.05
BACK_OFF = 1.25
RECOVER = 1.05
MAX_SLOWER = 8.0


class DrawBudget:
    """One per server process: how often a tab may draw so that all the tabs drawing share
    ``share`` of a core (CPU time of the loop's thread), and so that the loop stays on time.

    A draw costs 5-10 ms of the loop's CPU (``python -m auv_ppc.bench.room``): seven tabs
    draw at UPDATE_HZ, fifty at about 1.4 Hz each. That share alone did not keep a full room
    answering: the viser thread's sending of each draw, the relays and the broker are not
    in a draw's CPU, and a busy machine takes the loop's core away. So the loop is also
    watched (:meth:`watch`): while its ticks come late the tabs draw less often
    (``slower``), until it is on time again. The runs themselves play on time whatever the
    tabs draw; a tab's first rows are drawn at once (the click's answer), and counted."""

    def __init__(self, share: float = DRAW_SHARE, window_s: float = 2.0):
        self.share, self.window_s = share, window_s
        self.cost_s = 0.005  # a draw's cost, learnt
        self.slower = 1.0  # the loop's lateness asks the tabs to draw this many times less often
        self._last: dict[int, float] = {}  # tab -> when it last drew
        self._watching: asyncio.AbstractEventLoop | None = None

    def spent(self, tab: int, seconds: float, now: float) -> None:
        self.cost_s += 0.1 * (seconds - self.cost_s)
        self._last[tab] = now
        if len(self._last) > 8 and min(self._last.values()) < now - self.window_s:
            self._last = {k: t for k, t in self._last.items() if t >= now - self.window_s}

    def interval(self) -> float:
        """Seconds between two draws of one tab."""
        return max(1.0 / UPDATE_HZ, len(self._last) * self.cost_s / self.share) * self.slower

    def forget(self, tab: int) -> None:
        self._last.pop(tab, None)

    def tick(self, late_s: float) -> None:
        """A tick of the loop's watch came ``late_s`` after it was due."""
        if late_s > LATE_S:
            self.slower = min(MAX_SLOWER, self.slower * BACK_OFF)
        else:
            self.slower = max(1.0, self.slower / RECOVER)

    def watch(self, loop: asyncio.AbstractEventLoop) -> None:
        """Tick on ``loop`` every TICK_S for as long as it runs (once per loop)."""
        if self._watching is loop:
            return
        self._watching, self.slower = loop, 1.0

        def tick(due: float) -> None:
            if self._watching is not loop:
                return
            now = loop.time()
            self.tick(now - due)
            loop.call_at(now + TICK_S, tick, now + TICK_S)

        loop.call_soon(tick, loop.time())


#: every tab of this process draws within it
DRAWS = DrawBudget()


class Track:
    """The rows received for one run, appended into a buffer that grows by doubling: a
    chunk costs its own rows, not a copy of every row so far (a demo run's 25,000 rows were
    copied whole at every draw)."""

    def __init__(self, run: RunView, owned: bool = True):
        self.run_id, self.law, self.owned = run.id, run.law, owned
        self.links: RunLinks = run.links
        self.status: RunStatus = run.status
        self.end_cause: EndCause | None = run.end_cause
        self.reason: str | None = run.reason
        self.t = 0.0
        self.metrics: dict[str, Any] | None = None
        self.events: list[dict[str, Any]] = []
        self.final = False
        self.busy = False  # its latest frames said the server could not keep its speed
        #: while queued: (place in line, seconds to wait or None), as the server last said
        self.queue: tuple[int, float | None] | None = None
        self._buf = np.zeros((0, len(COL)))
        self._n = 0  # rows held: self._buf[: self._n]

    @property
    def margin(self) -> float | None:
        """The run's minimum funnel margin (its metrics, once it has ended; < 0: its errors
        left their funnels at some time)."""
        m = (self.metrics or {}).get("min_funnel_margin")
        return float(m) if isinstance(m, int | float) else None

    def add(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.float64)
        n = self._n + len(rows)
        if n > len(self._buf) or (not self._n and rows.shape[1:] != self._buf.shape[1:]):
            grown = np.empty((max(n, 2 * len(self._buf), 1024), *rows.shape[1:]))
            grown[: self._n] = self._buf[: self._n]
            self._buf = grown
        self._buf[self._n : n] = rows
        self._n = n

    @property
    def rows(self) -> np.ndarray:
        """Every row so far, in order (a view: later rows never change what it holds)."""
        return self._buf[: self._n]


def ended_laws(tracks: Sequence[Track], t_shown: float) -> dict[str, float]:
    """The laws of a pair drawn past their end at ``t_shown`` (law -> end time, s): a run
    that is over whose last row is before the time shown (``signals.ended_laws``). A run
    shown alone never is: its plots end with it."""
    if len(tracks) < 2:
        return {}
    # the run's time at its end (its status says it), at least its last row's
    ends = [(tr.law, max(tr.t, float(tr.rows[-1, COL["t"]]))) for tr in tracks if tr.final and len(tr.rows)]
    return signals.ended_laws(ends, t_shown)


class Canvas:
    """What a tab draws runs into: the 3D scene, the plots, the time and the progress."""

    def __init__(self, client: viser.ClientHandle, scene: SceneView, plots: PlotPanel, run: RunPanel):
        self.client, self.scene, self.plots, self.run = client, scene, plots, run
        self.duration = 1.0  # simulated s of the runs shown: the progress bar's 100 %
        self.gain_start: float | None = None  # K2 at the start of the paper's law's run shown

    def prepare(self, sc: Scenario, laws: list[str]) -> None:
        """The scene and plots for runs of ``sc`` by ``laws`` (one, or the compare pair)."""
        self.duration = sc.duration
        self.scene.draw_reference(sc)
        self.scene.show_laws(laws)
        self.plots.compare(len(laws) == 2)
        # the sway mismatch's limit, of the paper's law only (the comparison law has none)
        self.gain_start = sc.controller.gains.K2 if "ppc" in laws else None
        self.plots.set_gain_start(self.gain_start)

    def clear(self) -> None:
        self.scene.clear_runs()
        self.plots.clear()
        self.run.speed_readout.clear()
        set_value(self.run.sim_time, 0.0)
        self.run.progress.value = 0.0

    def show_state(
        self,
        rows: np.ndarray,
        other: np.ndarray | None,
        t: float,
        t_progress: float,
        tracks: Sequence[Track] = (),
    ) -> None:
        """The reference point, funnel and camera at the last of ``rows``, the plots, the
        simulated time ``t`` and the progress at ``t_progress`` (a replay: the timeline's);
        ``tracks``: the runs shown (their events and ids, for the plots' markers and reads).

        ``other``: the comparison law's rows; where they reach past the last of ``rows`` (the
        paper's law ended, the comparison law goes on) the time, the reference and the plots
        go on with them, and the plots say which law ended (``PlotPanel.update``'s ``ended``)."""
        last = rows[-1]
        if other is not None and len(other) and other[-1, COL["t"]] > last[COL["t"]]:
            last = other[-1]
        t = max(t, float(last[COL["t"]]))
        self.scene.reference_at(last)
        if tracks and tracks[0].law == "ppc" and self.gain_start is not None:
            # the sideways gauge at the paper's law's vehicle (``rows`` are its rows)
            mine = rows[-1]
            k2 = signals.gain_over_time(mine[None, COL["t"]], self.gain_start, tracks[0].events, "K2")
            self.scene.sway_at(mine, float(k2[0]))
        # a live run's latest event (a pause) may be past its last frame: the plots' "now"
        live = bool(tracks) and not tracks[0].final
        t_now = max([t, *(float(e["t"]) for e in tracks[0].events)]) if live else t
        self.plots.update(
            rows,
            other,
            events=tracks[0].events if tracks else (),
            run_ids=[tr.run_id for tr in tracks],
            final=bool(tracks) and all(tr.final for tr in tracks),
            t_now=t_now,
            ended=ended_laws(tracks, t),
        )
        set_value(self.run.sim_time, round(t, 2))
        self.run.progress.value = float(min(100.0, 100.0 * t_progress / max(self.duration, 1e-9)))


class LiveView:
    """The runs a tab follows live: its own (Run, Compare) or one it watches by id.

    ``on_rows(track)`` hears of each chunk of rows (the demo's pacing), ``on_events()`` of a
    change to a run's event log, ``on_end()`` of a run whose stream ended (all ended: the
    session says how), ``on_status(track)`` of a status message (a queued run's place)."""

    def __init__(
        self,
        runs: Runs,
        canvas: Canvas,
        on_rows: Callable[[Track], None],
        on_events: Callable[[], None],
        on_end: Callable[[], None],
        on_status: Callable[[Track], None] | None = None,
    ):
        self.runs, self.canvas = runs, canvas
        self.on_rows, self.on_events, self.on_end = on_rows, on_events, on_end
        self.on_status = on_status
        self.tracks: dict[str, Track] = {}
        self.tasks: list[asyncio.Task[None]] = []
        self.closed = False
        self._last_draw = 0.0

    @property
    def first(self) -> Track | None:
        """The tab's first run (the paper's law of a compare pair)."""
        return next(iter(self.tracks.values()), None)

    def owned_live(self) -> list[Track]:
        """The runs this tab started that have not ended."""
        return [t for t in self.tracks.values() if not t.final and t.owned]

    @property
    def all_final(self) -> bool:
        return bool(self.tracks) and all(t.final for t in self.tracks.values())

    async def follow(self, runs: Sequence[RunView], owned: bool) -> None:
        """Subscribe to ``runs`` and start consuming them."""
        DRAWS.watch(asyncio.get_running_loop())
        for run in runs:
            track = Track(run, owned)
            self.tracks[run.id] = track
            sub = await self.runs.subscribe(run.id)
            self.tasks.append(asyncio.get_running_loop().create_task(self._consume(track, sub)))

    def clear(self) -> None:
        """Stop following (the runs go on: stopping them is the session's)."""
        for task in self.tasks:
            task.cancel()
        self.tasks.clear()
        self.tracks.clear()

    def close(self) -> None:
        self.closed = True
        DRAWS.forget(id(self))
        for task in self.tasks:
            task.cancel()

    async def _consume(self, track: Track, sub: Subscription) -> None:
        try:
            async for msg in sub:
                if self.closed:
                    return
                payload = msg.payload
                first_rows = False
                if msg.is_frames and len(msg.frame_rows):
                    # the click's answer: its first rows (the start) and the first that move
                    first_rows = not len(track.rows) or track.rows[-1, COL["t"]] <= 0.0
                    rows = msg.frame_rows
                    track.add(rows)
                    track.t = float(msg.t_sim if msg.t_sim is not None else rows[-1, COL["t"]])
                    track.busy = msg.busy
                    self.on_rows(track)
                    if track.status == RunStatus.QUEUED:
                        track.status, track.queue = RunStatus.RUNNING, None
                elif isinstance(payload, StatusPayload):
                    track.status, track.end_cause = payload.status, payload.end_cause
                    track.reason = payload.reason
                    if payload.metrics is not None:
                        track.metrics = payload.metrics
                    track.final = track.final or payload.final
                    pos = payload.queue_position
                    queued = payload.status == RunStatus.QUEUED
                    track.queue = (pos, payload.queue_wait_s) if queued and pos is not None else None
                    if self.on_status is not None:
                        self.on_status(track)
                elif isinstance(payload, HelloPayload):
                    track.status = payload.status
                    track.events = [e.model_dump(mode="json") for e in payload.events]
                    self.on_events()
                elif isinstance(payload, EventPayload):
                    track.events.append(payload.event.model_dump(mode="json"))
                    self.on_events()
                # a run's first rows are drawn at once, and its first rows past the start
                # (the click's answer: the start alone does not move, and in a full room the
                # budget held the first movement back by its interval, seconds); after that at
                # most UPDATE_HZ times a second. Only a draw that drew rows counts: the
                # hello before any rows used to hold the first frame back by 1/UPDATE_HZ
                now = time.monotonic()
                if track.final or first_rows or now - self._last_draw >= DRAWS.interval():
                    self._counted_draw(now)
                if track.final:
                    break
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("dashboard: stream of run %s failed", track.run_id)
        finally:
            track.final = track.final or not track.status.live
            if not self.closed and self.tracks.get(track.run_id) is track:
                self._counted_draw(time.monotonic())
                self.on_end()

    def _counted_draw(self, now: float) -> None:
        """Draw, and charge the draw's CPU to the budget (every draw, the first and the last
        included: the loop spends them all)."""
        cpu0 = time.thread_time()  # the loop's own CPU: not the machine's load
        drew = self.draw()
        DRAWS.spent(id(self), time.thread_time() - cpu0, now)
        if drew:
            self._last_draw = now

    def draw(self) -> bool:
        """The live state: poses, new trail chunks, the funnel, the plots, time and progress;
        False if there were no rows to draw yet.

        A run that ends keeps its last state in the scene."""
        tracks = list(self.tracks.values())
        if not tracks:
            return False
        main = tracks[0]
        scene = self.canvas.scene
        with self.canvas.client.atomic():
            for track in tracks:
                rows = track.rows
                if len(rows):
                    scene.pose(track.law, rows[-1])
                    scene.append_trail(track.law, rows)
            rows = main.rows
            if not len(rows):
                return False
            # the pair's time: the law that goes on once the other has ended
            t = max(tr.t for tr in tracks if len(tr.rows))
            busy = any(tr.busy for tr in tracks if not tr.final)
            self.canvas.run.speed_readout.frame(t, controls.SPEEDS[self.canvas.run.speed.value], busy)
            self.canvas.show_state(rows, tracks[1].rows if len(tracks) > 1 else None, t, t, tracks)
        return True
