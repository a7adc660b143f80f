"""Pacing: how a tab's own runs play. The Speed box, demo mode's pacing of a run, and Pause.

A demo run starts slowly, because its transient (the funnels closing in) is the thing to
watch: its first ``DEMO_SLOW_UNTIL_S`` simulated seconds play at ``DEMO_SLOW``, the rest at
``DEMO_FAST``. The Speed box says before Run what a run will start at; a speed the person
picks wins over the pacing, for the rest of that run. Pause pauses the tab's own live runs
(or resumes them) and says so on its button.
"""

from __future__ import annotations

import logging

import viser

from server.model import ControlKind, RunStatus, Speed
from web import controls
from web.bridge import Bridge
from web.live import LiveView, Track
from web.panels import RunPanel
from web.replay import REPLAY_MAX_SPEED
from web.runs import Runs
from web.writes import OwnWrites

log = logging.getLogger("auv_ppc.web")

#: a demo run starts slowly (the transient, the funnels closing in, is the thing to watch):
#: its first DEMO_SLOW_UNTIL_S simulated seconds at DEMO_SLOW, then DEMO_FAST
DEMO_SLOW = "2x"  # the first 20 simulated seconds take >= 10 s of wall time
DEMO_SLOW_UNTIL_S = 20.0
DEMO_FAST = "10x"
EXPERT_SPEED = "10x"


def initial_speed(demo: bool) -> str:
    """What the Speed box says before a run: the speed the run will start at."""
    return DEMO_SLOW if demo else EXPERT_SPEED


class Pacing:
    """The Speed box, Demo mode box and Pause button of a tab (``ui``) and the pacing of its
    own live runs (``live``, steered through ``runs``)."""

    def __init__(self, ui: RunPanel, writes: OwnWrites, runs: Runs, live: LiveView, bridge: Bridge):
        self.ui, self.speed, self.demo, self.writes = ui, ui.speed, ui.demo, writes
        self.runs, self.live, self.bridge = runs, live, bridge
        self.pacing = False  # a demo run at DEMO_SLOW, to speed up at DEMO_SLOW_UNTIL_S
        self.paced_up = False  # the pacing (not the person) set DEMO_FAST
        self.paused = False  # Pause has paused the tab's runs (its button says Resume)

    def show(self, label: str) -> None:
        """``label`` into the Speed box, as the tab's own write (it is not sent to the runs)."""
        self.writes.write(self.speed, label)

    def show_initial(self, demo: bool) -> None:
        """The Speed box says what the next run starts at (unless a run of the tab plays)."""
        if not self.live.owned_live():
            self.show(initial_speed(demo))

    def chosen(self) -> None:
        """The person picked a speed (the box's callback): it wins over the demo's pacing."""
        if self.writes.active:
            return
        self.pacing = self.paced_up = False
        self.bridge.spawn(self.send())

    def start(self) -> Speed:
        """A run of the tab starts: its speed (``controls.SPEEDS``). Demo mode paces a run
        that starts at the demo's slow speed (the Speed box says it before Run); one the
        person chose another speed for runs at that speed throughout."""
        self.pacing = bool(self.demo.value) and self.speed.value == DEMO_SLOW
        return controls.SPEEDS[self.speed.value]

    def frames(self, track: Track) -> bool:
        """Frames of ``track`` arrived: a demo run past its slow start is sped up (True:
        the tab says so)."""
        if not self.pacing or track.t < DEMO_SLOW_UNTIL_S or not track.owned:
            return False
        self.pacing = False
        self.paced_up = True
        self.show(DEMO_FAST)
        self.bridge.spawn(self.send())
        return True

    def unpause(self) -> None:
        """The tab's runs are not paused (they start, or have all ended)."""
        self.ui.pause_btn.label = "Pause"
        self.paused = False

    def ended(self) -> None:
        """Every run of the tab has ended: the next demo run starts slowly again."""
        self.unpause()
        self.pacing = False
        if self.paced_up and self.demo.value:
            self.show(DEMO_SLOW)
        self.paced_up = False
        self.ui.speed_readout.ended(self.speed.value)

    async def send(self) -> None:
        """The Speed box's speed, to each running or paused run of the tab."""
        for t in self.live.owned_live():
            if t.status in (RunStatus.RUNNING, RunStatus.PAUSED):
                try:
                    await self.runs.control(t.run_id, ControlKind.SPEED, controls.SPEEDS[self.speed.value])
                except Exception as exc:
                    log.info("dashboard speed: %s", exc)

    async def pause(self) -> bool | None:
        """Pause the tab's own live runs, or resume them: the button says which it does
        next. Returned: whether they are now paused (None: the tab has no live run)."""
        kind = ControlKind.RESUME if self.paused else ControlKind.PAUSE
        for t in self.live.owned_live():
            try:
                await self.runs.control(t.run_id, kind)
            except Exception as exc:  # ended meanwhile
                log.info("dashboard %s: %s", kind, exc)
        self.paused = not self.paused
        pause_btn = self.ui.pause_btn
        pause_btn.label = "Resume" if self.paused else "Pause"
        pause_btn.icon = viser.Icon.PLAYER_PLAY if self.paused else viser.Icon.PLAYER_PAUSE
        first = self.live.first
        if first is None or first.final:
            return None
        return self.paused

    def replay_speed(self) -> float:
        """The speed a replay plays at, simulated s a second ("as fast as possible": 100)."""
        speed = controls.SPEEDS[self.speed.value]
        return REPLAY_MAX_SPEED if speed == "max" else float(speed)
