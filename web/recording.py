"""A run that cannot keep its speed, played from a recording instead (issue 22 item 10).

On a busy machine a paper case asked to play at 10x plays at 3x for minutes. When the
server says a run of the tab is ``busy`` (its frames came late) for ``SLOW_AFTER_S`` wall
seconds in a row (``SlowWatch``), the run panel offers to play it from a recording at the
asked speed:

* a stored run of the same scenario that ran to its end without being steered
  (``find_recording``) is opened in the replay and played at the asked speed;
* without one, the same scenario is recorded at "max" (computed ahead as fast as the server
  can), its progress said as it goes (``recording_text``), and once it has ended it is played
  in the replay at the asked speed, at once: the person asked for exactly that by pressing
  "Record it, then play", so a second button would only ask the same thing again.

The words are plain in demo mode, technical otherwise. ``RecordingOffer`` is the flow of
one tab: it watches the tab's frames, makes and withdraws the offer, records and plays. On
the event loop only.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Sequence
from typing import Any, Protocol

from server.model import ControlKind, RunOptions, RunStatus, RunView
from sim_core.scenario import Scenario
from web import controls
from web.bridge import Bridge
from web.live import LiveView, Track
from web.pacing import Pacing
from web.panels import RunPanel
from web.replay import Replay
from web.runs import Runs

#: a run busy this long in a row (wall s) is offered a recording; a one-frame blip is not
SLOW_AFTER_S = 3.0
#: how many stored runs (newest first) are looked through for a recording of a scenario
SEARCH_RUNS = 500
#: a stored run that ended so is a recording of its scenario: it ran to its own end
RECORDED = frozenset({RunStatus.FINISHED, RunStatus.DIVERGED})


class SlowWatch:
    """Whether the tab's run has been busy for ``after_s`` wall seconds in a row."""

    def __init__(self, after_s: float = SLOW_AFTER_S):
        self.after_s = after_s
        self._since: float | None = None  # when the current busy stretch began

    def frame(self, busy: bool, now: float) -> bool:
        """A frame arrived at ``now`` (monotonic s); True: busy for ``after_s`` in a row."""
        if not busy:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= self.after_s

    def reset(self) -> None:
        self._since = None


def canonical(record: dict[str, Any] | Scenario) -> str:
    """A scenario as one canonical JSON text: two runs of the same scenario give the same
    text, whichever way their record was written (defaults filled in, keys sorted)."""
    sc = record if isinstance(record, Scenario) else Scenario.from_record(record)
    return json.dumps(sc.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def is_recording_of(run: RunView, scenario: str, laws: int) -> bool:
    """Whether the stored ``run`` recorded ``scenario`` (canonical JSON) as it was set: it
    ran to its own end with no gain change (a pause or a speed change leaves its rows as
    they would be; a gain change does not), as one run of ``laws`` (1, or the compare pair)."""
    if run.live or run.status not in RECORDED:
        return False
    if any(e.type == ControlKind.SET_GAINS for e in run.events):
        return False
    if max(1, len(run.group_members)) != laws:
        return False
    try:
        return canonical(run.scenario) == scenario
    except Exception:  # a record this code no longer reads
        return False


async def find_recording(runs: Runs, scenario: Scenario, laws: int, search: int = SEARCH_RUNS) -> str | None:
    """The id of the newest stored recording of ``scenario`` (its first run, the paper's
    law of a pair), or None."""
    want = canonical(scenario)
    offset, page_size = 0, 100
    while offset < search:
        page = await runs.list_runs(offset, page_size)
        for run in page.data:
            if is_recording_of(run, want, laws):
                return run.group_members[0] if run.group_members else run.id
        if len(page.data) < page_size:
            return None
        offset += page_size
    return None


def speed_label(speed: float) -> str:
    """10.0 -> "10x"."""
    return f"{speed:g}x"


def offer_text(plain: bool, asked: float, found: bool) -> str:
    """The words above the offer's button (the speed it plays at is the Speed line's)."""
    if plain:
        if found:
            return (
                f"This computer is too busy to show it at {speed_label(asked)}. A recording of it is ready."
            )
        return (
            f"This computer is too busy to show it at {speed_label(asked)}. It can record it first, "
            "as fast as it can, then play the recording at that speed."
        )
    if found:
        return (
            f"The server cannot keep {speed_label(asked)}: a stored run of the same scenario "
            "ran to its end, and can be replayed at that speed."
        )
    return (
        f"The server cannot keep {speed_label(asked)}: no stored run of this scenario. It can "
        'be computed at speed "max" first, then replayed at the asked speed.'
    )


def offer_label(plain: bool, asked: float, found: bool) -> str:
    """The offer's button (demo mode's large type holds about 22 characters on it)."""
    speed = speed_label(asked)
    if plain:
        return f"Play recording at {speed}" if found else f"Record, play at {speed}"
    return f"Play the recording at {speed}" if found else f"Record it, then play at {speed}"


def recording_text(plain: bool, t: float, duration: float, asked: float) -> str:
    """What the tab says while a recording is computed: how far it has got."""
    if plain:
        return (
            f"Recording: {t:.0f} of {duration:.0f} s done. It will play at {speed_label(asked)} "
            "as soon as it is ready."
        )
    return (
        f'Recording at speed "max": {t:.0f} of {duration:.0f} s computed. The replay plays at '
        f"{speed_label(asked)} when it has ended."
    )


def playing_text(plain: bool, run_id: str, asked: float) -> str:
    """What the tab says as it plays a recording in the replay."""
    if plain:
        return f"Playing the recording at {speed_label(asked)}."
    return f"Replaying stored run `{run_id}` at {speed_label(asked)} (the timeline under the plots)."


def recording_failed(plain: bool, runs: Sequence[RunView]) -> str:
    """A recording that ended without reaching its end (cancelled, failed)."""
    run = runs[0]
    if plain:
        return "The recording stopped before its end, so there is nothing to play."
    return (
        f"Recording run `{run.id}` ended {run.status}: {run.reason or 'no reason given'}; nothing to replay."
    )


class Tab(Protocol):
    """What the offer needs of its tab (``web.session.Session``)."""

    runs: Runs
    ui: RunPanel
    bridge: Bridge
    pacing: Pacing
    live: LiveView
    closed: bool
    replay: Replay | None
    run_label: str
    #: the scenarios of the tab's own runs as they started (one, or the compare pair)
    scenarios: list[Scenario]

    def say(self, text: str) -> None: ...

    async def stop_runs(self) -> None: ...

    def reset_view(self) -> None: ...

    async def open_run(self, run_id: str, at: float | None = None) -> None: ...


class RecordingOffer:
    """A tab's offer to play its too slow run from a recording (the module's flow)."""

    def __init__(self, tab: Tab):
        self.tab = tab
        self.slow = SlowWatch()  # is the tab's run too slow for its speed?
        self.offered = False  # the offer has been made (or is moot) for the runs shown
        self.found: str | None = None  # the stored recording the offer found (None: to record)
        self.recording: list[str] = []  # the runs recording the scenario at "max"
        self.recorder: asyncio.Task[None] | None = None  # follows them, then plays them

    def frame(self, track: Track) -> None:
        """Frames of ``track`` arrived: a run of the tab's own, busy (the server cannot keep
        its speed) for ``SLOW_AFTER_S`` in a row, is offered a recording."""
        tab = self.tab
        if self.offered or not track.owned or track.final or not tab.scenarios:
            return
        asked = controls.SPEEDS[tab.ui.speed.value]
        busy = any(t.busy for t in tab.live.tracks.values() if not t.final)
        if asked == "max" or tab.pacing.paused:  # as fast as it can is never too slow
            busy = False
        if not self.slow.frame(busy, time.monotonic()):
            return
        self.offered = True
        tab.bridge.spawn(self._make(float(asked)))

    async def _make(self, asked: float) -> None:
        """Offer the stored recording of the tab's scenario, or to record it, at ``asked``."""
        tab = self.tab
        scenarios = tab.scenarios
        found = await find_recording(tab.runs, scenarios[0], len(scenarios))
        if tab.closed or scenarios is not tab.scenarios or not tab.live.owned_live():
            return  # the tab has moved on meanwhile
        self.found = found
        ui, plain = tab.ui, bool(tab.ui.demo.value)
        ui.offer_md.content = offer_text(plain, asked, found is not None)
        ui.offer_btn.label = offer_label(plain, asked, found is not None)
        ui.offer_md.visible = ui.offer_btn.visible = True

    def hide(self) -> None:
        ui = self.tab.ui
        ui.offer_md.visible = ui.offer_btn.visible = False
        ui.offer_md.content = ""

    def withdraw(self) -> None:
        """The tab's run was steered: no longer its scenario as stored, so no recording."""
        self.offered = True
        self.hide()

    def reset(self) -> None:
        """New runs, or none, are shown: they may be offered a recording afresh."""
        self.slow.reset()
        self.offered, self.found = False, None
        self.hide()

    async def take(self) -> None:
        """The offer's button: stop the slow run, and play the scenario from a recording at
        the speed asked (the Speed box's), recording it first at "max" if none is stored."""
        tab = self.tab
        scenarios = tab.scenarios
        if not scenarios or not tab.ui.offer_btn.visible:  # withdrawn (a gain change) or gone
            return
        self.hide()
        asked = tab.pacing.replay_speed()
        # one may have been stored since the offer was made
        found = self.found or await find_recording(tab.runs, scenarios[0], len(scenarios))
        if found is not None:
            await self._play(found, asked)
            return
        await tab.stop_runs()
        label = tab.run_label
        tab.reset_view()
        runs = await tab.runs.start(scenarios, RunOptions(speed="max"))
        tab.scenarios, tab.run_label = scenarios, label
        self.recording = [r.id for r in runs]
        tab.ui.show_running(True)  # Stop stops the recording
        tab.say(recording_text(bool(tab.ui.demo.value), 0.0, scenarios[0].duration, asked))
        self.recorder = asyncio.get_running_loop().create_task(self._record(asked))
        self.recorder.add_done_callback(self._recorder_done)

    def _recorder_done(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None and not self.tab.closed:
            self.tab.say(f"**The recording failed:** {task.exception()}")

    async def _record(self, asked: float) -> None:
        """Say how far the recording has got until it ends, then play it at ``asked``."""
        tab = self.tab
        ids, duration = self.recording, tab.scenarios[0].duration
        while True:
            views = [await tab.runs.get(i) for i in ids]
            if not any(v.live for v in views):
                break
            t = min(v.progress.t for v in views)
            tab.say(recording_text(bool(tab.ui.demo.value), t, duration, asked))
            tab.ui.progress.value = float(min(100.0, 100.0 * t / max(duration, 1e-9)))
            await asyncio.sleep(0.5)
        self.recording, self.recorder = [], None
        tab.ui.show_idle()
        if views[0].status not in RECORDED:
            tab.say(recording_failed(bool(tab.ui.demo.value), views))
            return
        await self._play(ids[0], asked)

    async def _play(self, run_id: str, asked: float) -> None:
        """Open the stored run ``run_id`` in the replay and play it from its start at ``asked``."""
        tab = self.tab
        await tab.open_run(run_id, at=0.0)
        if tab.replay is None:
            return
        tab.bridge.spawn(tab.replay.toggle_play(asked))
        tab.say(playing_text(bool(tab.ui.demo.value), run_id, asked))

    async def stop(self) -> None:
        """Stop a recording being computed (Stop, Reset, another run or replay)."""
        recorder, self.recorder = self.recorder, None
        if recorder is not None and recorder is not asyncio.current_task():
            recorder.cancel()
        for run_id in self.recording:
            await self.tab.runs.cancel(run_id)
        self.recording = []
