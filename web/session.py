"""One browser tab: its GUI, its scene nodes, its runs (``Session(service, loop, client)``,
and ``studies=`` the study service for its Studies tab).

A tab shows either its own live runs (Run, optionally with Compare), a run it watches by id
(live: it streams; ended: a replay), or a replay of a stored run with a timeline slider.
The session wires the pieces, each in its own module:

* ``web.panels``: the panel builders (each returns a dataclass of its handles);
* ``web.scenario_form``: the preset and the Scenario details read as a Scenario, with
  ``web.gain_form`` (the Gains folder) and ``web.entries`` (entry validation);
* ``web.pacing``: the Speed box, demo mode's pacing of a run, and Pause;
* ``web.status``: what the status line and the Results tab say of the tab's runs;
* ``web.demo_mode``: what demo mode changes in the tab;
* ``web.history``: the History tab's list of stored runs;
* ``web.live``: the live view (follows runs, consumes their frames, draws them);
* ``web.replay``: the replay of stored runs (their history, the timeline, Play);
* ``web.coalescer``: the gain coalescer (a slider drag reaches the run as one change);
* ``web.recording``: a run too slow for its speed, offered and played from a recording;
* ``web.sharing``: the Share button's links, and the link a tab opens on;
* ``web.bridge``: the thread/loop bridge, and the one locking policy: all of a tab's state
  is changed on the service's event loop; viser's callbacks only hand work to it.

A tab may open on a link (``opening``: the page's query, :mod:`web.links`): a stored run
shown at a moment to replay on from, or a what-if filled into the form, ready to Run; its
Share button gives those links for what it shows (``origin``: the page's, as the browser
sent it).

Another tab of the plot panel (e.g. a Studies tab) may start a run in this tab's 3D scene
with :meth:`Session.play_scenario`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

import viser
from pydantic import ValidationError

from server.model import ControlKind, CreatedRun, EndCause, RunOptions, RunStatus, RunView
from server.quotas import owner_of
from server.service import RunService
from server.studies import StudyService
from sim_core.errors import describe
from sim_core.presets import with_overrides
from sim_core.scenario import Scenario
from web import panels, plain, recording, share_words, sharing, status, studies_tab, wording
from web.bridge import Bridge
from web.coalescer import Coalescer
from web.demo_mode import DemoMode
from web.history import History
from web.live import UPDATE_HZ, Canvas, LiveView, Track
from web.pacing import DEMO_FAST, Pacing, initial_speed
from web.replay import Replay, hide_controls, stored_tracks
from web.runs import Runs
from web.scenario_form import ScenarioForm
from web.scene import SceneView
from web.writes import OwnWrites, set_value

__all__ = ["Session", "UPDATE_HZ"]

GAIN_COALESCE_S = 0.15  # slider changes within this long go to the run as one set_gains
CAMERA_RESEND_S = (0.5, 2.0)  # after a tab connects (see Session.__init__)


class Session:
    """A tab. Built, and afterwards used, on the service's event loop (``loop``)."""

    def __init__(
        self,
        service: RunService,
        loop: asyncio.AbstractEventLoop,
        client: viser.ClientHandle,
        demo: bool = True,
        client_key: str | None = None,
        studies: StudyService | None = None,
        opening: str | None = None,
        origin: str = "",
        token_required: bool = False,
    ):
        #: every call into the run service; it keeps this tab's control tokens and passes its
        #: client key (who the browser is, for the per-client quotas; None: in-process, none)
        self.runs = Runs(service, client_key)
        self.loop = loop
        self.bridge = Bridge(loop, on_error=self.say)
        self.client = client
        self.closed = False
        self.writes = OwnWrites()  # raised while the session itself writes inputs
        self._fix: dict[str, float] | None = None  # the gains the last divergence suggested
        self._queue = status.QueueWatch()  # the status line of a queued run of the tab
        self.run_label = ""  # what the tab's runs are (wording.scenario_label)
        self.run_words = ""  # the same in demo mode's words (web.plain.scenario_words)
        self.run_scenario: Scenario | None = None  # the scenario of the tab's runs
        #: the run panel's Details in demo mode, besides its terms: how the runs ended in
        #: expert mode's words, and the gains Try the fix sets
        self._ended_words: list[str] = []
        self._fix_words = ""
        self.replay: Replay | None = None
        #: the scenarios of the tab's own runs as they started (one, or the compare pair)
        self.scenarios: list[Scenario] = []
        self.scene = SceneView(client)
        self.origin = origin  # the page's scheme://host:port, for the Share links
        self.token_required = token_required

        gui = client.gui
        #: who the tab is, where a user's token opened it (server.users): "Signed in as NAME"
        self.signed_in = panels.build_signed_in(gui, owner_of(client_key))
        self.ui = panels.build_run_panel(gui, demo, initial_speed(demo))
        self.scenario_in = panels.build_scenario_inputs(gui)
        self.gains = panels.build_gains(gui)
        self.tabs = panels.build_plot_tabs(gui, demo)
        # the Studies tab (issue 11): its studies go through the study service the dashboard
        # was started with (None: the tab says studies are not available); a sample or tuned
        # gains are played here as this tab's live run
        self.studies_tab = studies_tab.build(
            gui, self.tabs.panel, studies, loop, self._play_study, client_key
        )
        panels.place_panels(gui, self.tabs.panel)
        self.plots = self.tabs.plots  # the PlotPanel (web.plots)
        self.plots.connect(self.runs, self.bridge)

        self.canvas = Canvas(client, self.scene, self.plots, self.ui)
        self.live = LiveView(
            self.runs, self.canvas, self._pace, self._show_events, self._maybe_done, self._queued
        )
        self.coalescer = Coalescer(self.bridge, GAIN_COALESCE_S, self._send_gains)
        self.form = ScenarioForm(
            self.ui, self.scenario_in, self.gains, self.writes, self.bridge, self.say, self.coalescer.add
        )
        self._entries = self.form.entries  # typed entries, checked once typing settles
        self.history = History(self.runs, self.tabs)
        self.pacing = Pacing(self.ui, self.writes, self.runs, self.live, self.bridge)
        self.offer = recording.RecordingOffer(self)  # a run too slow for its speed (web.recording)
        self.sharing = sharing.Sharing(self)  # the Share button and the page's link (web.sharing)
        folders = (self.scenario_in.folder, self.gains.folder)
        self.demo_mode = DemoMode(
            self.ui, self.tabs, folders, self.studies_tab, self.pacing, self.live, self.writes
        )
        self._wire()
        self.load_preset()
        self.set_demo(demo)
        # one CI run showed no reference in view within 30 s of load (not reproduced, cause
        # unknown); in case it was the camera set as the tab connects, set it again shortly
        # after, until a run takes the camera
        for delay in CAMERA_RESEND_S:
            self.bridge.later(delay, self._settle_camera)
        if opening:
            self.bridge.spawn(self.sharing.open_link(opening))

    def _wire(self) -> None:
        """Every GUI callback: each hands its work to the loop (web.bridge). The scenario
        form (its entries and the Gains folder) and the History list wire their own."""
        ui, tabs, on, spawn = self.ui, self.tabs, self.bridge.handler, self.bridge.spawn
        for part in (self.form, self.history):
            part.wire(self.bridge)
        ui.demo.on_update(on(lambda: self.set_demo(self.ui.demo.value)))
        ui.run_btn.on_click(lambda _: spawn(self._run()))
        ui.stop_btn.on_click(lambda _: spawn(self.stop_runs()))
        ui.pause_btn.on_click(lambda _: spawn(self._pause()))
        ui.reset_btn.on_click(lambda _: spawn(self._reset()))
        ui.speed.on_update(on(self.pacing.chosen))
        ui.preset.on_update(on(self._preset_chosen))
        ui.follow.on_update(on(lambda: setattr(self.scene, "follow", self.ui.follow.value)))
        ui.fix_btn.on_click(on(self._apply_fix))
        ui.offer_btn.on_click(lambda _: spawn(self.offer.take()))
        tabs.open_btn.on_click(lambda _: spawn(self.open_run(self.tabs.run_id_in.value.strip())))
        tabs.timeline.on_update(on(self._timeline_moved))
        tabs.play_btn.on_click(lambda _: spawn(self._toggle_play()))
        ui.share_btn.on_click(on(self.sharing.share))

    # --- the tab's life -------------------------------------------------------------------

    @property
    def tracks(self) -> dict[str, Track]:
        """The runs the tab follows live (run id -> Track)."""
        return self.live.tracks

    def _settle_camera(self) -> None:
        if self.closed or self.tracks or self.replay is not None or not self.ui.follow.value:
            return
        self.scene.look_at_start()

    def close(self) -> None:
        """The tab has gone: stop following, and stop its own runs (not those it watches)."""
        self.closed = True
        self.studies_tab.close()
        owned = self.live.owned_live()
        self.live.close()
        if self.replay is not None:
            self.replay.close()
        for t in owned:
            self.bridge.spawn(self.runs.cancel(t.run_id))
        self.bridge.spawn(self.offer.stop())

    def say(self, text: str) -> None:
        """``text`` on the status line."""
        self.ui.status_md.content = text

    def set_demo(self, on: bool) -> None:
        """Demo mode on or off (``web.demo_mode``): the run panel's Details, the History list
        (from its next Refresh) and the Results in the mode's words."""
        self.demo_mode.set(on)
        self.scene.set_plain(on)
        self.history.plain = on
        self._show_details()
        shown = self.replay.tracks if self.replay is not None else list(self.tracks.values())
        if shown and all(t.final for t in shown):
            self._show_results(list(shown))

    @property
    def plain(self) -> bool:
        """Whether the tab speaks demo mode's plain words (``web.plain``)."""
        return self.demo_mode.on

    def label(self) -> str:
        """What the tab's runs are, in the mode's words."""
        return self.run_words if self.plain else self.run_label

    def _show_details(self) -> None:
        """The run panel's Details folder: in demo mode, expert mode's words for the panel's
        plain ones (``web.plain.run_details``); in expert mode, none."""
        ui = self.ui
        ui.details_folder.visible = self.plain
        if self.plain:
            ui.details_md.content = plain.run_details(self.run_scenario, self._ended_words, self._fix_words)

    def _set_speed_value(self, label: str) -> None:
        """``label`` into the Speed box, as the tab's own write (``Pacing.show``)."""
        self.pacing.show(label)

    # --- scenario -------------------------------------------------------------------------

    def _preset_chosen(self) -> None:
        """A preset chosen in the dropdown (not the tab's own relabelling of it)."""
        if not self.writes.active:
            self.load_preset()

    def load_preset(self) -> None:
        """The chosen preset's scenario into the inputs and the scene."""
        sc = self.form.load()
        if not self.tracks and self.replay is None:
            self.scene.draw_reference(sc)
            set_value(self.ui.sim_time, 0.0)

    def scenario_from_inputs(self) -> Scenario:
        """The preset with this tab's edits (``ScenarioForm.read``: ValidationError, naming
        the field and its bounds, for bad values)."""
        return self.form.read()

    def _apply_fix(self) -> None:
        """The gains the last divergence suggested, into the sliders (the next Run uses them)."""
        fix = self._fix
        if not fix:
            return
        self.form.gains.apply(fix)
        self.ui.fix_btn.visible = False
        self.ui.fix_md.content = ""
        self.scene.clear_divergence()  # its sentence is of the run the fix is for
        self.say(status.gains_set(fix, plain=self.plain))

    def _send_gains(self, changes: dict[str, Any]) -> None:
        """The coalesced gain changes, to each running run of this tab."""
        if not changes:
            return
        for t in self.tracks.values():
            if t.status == RunStatus.RUNNING and t.owned:
                self.offer.withdraw()  # a steered run is no longer its scenario as stored
                self.bridge.spawn(self.runs.control(t.run_id, ControlKind.SET_GAINS, changes))

    # --- run controls -----------------------------------------------------------------

    async def _run(self) -> None:
        try:
            sc = self.scenario_from_inputs()
        except ValidationError as exc:  # nothing starts: the model's own words say why
            self.say("**Cannot run:** " + "; ".join(describe(exc)))
            return
        if self.ui.compare.value:  # the pair, on the same disturbance
            await self._start([with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")])
        else:
            await self._start([sc])

    def _taken(self, sc: Scenario, label: str | None) -> None:
        """A click on Run is taken: the button waits and the line says which run is asked
        for, before the service answers (in a full room that took a second or more, and the
        page went on saying "Ready." with Run offered as if nothing had been clicked)."""
        self.ui.run_btn.disabled = True
        words = plain.scenario_words(sc) if self.plain else wording.scenario_label(sc)
        self.say(status.starting(label or words))

    def _play_study(self, scenario: Scenario, label: str) -> None:
        """The Studies tab's "replay" and "run with these gains" (from any thread)."""
        self.bridge.spawn(self.play_scenario(scenario, label))

    async def play_scenario(self, scenario: Scenario, label: str) -> list[CreatedRun]:
        """Start ``scenario`` as this tab's live run, as Run does (the tab's own run: its
        Stop, Pause and gain sliders steer it), shown as ``label`` in the status, History
        and Results. For another tab of the plot panel (e.g. a Studies tab: "replay a
        sample live in the 3D scene"); a coroutine of the event loop: from a viser callback,
        hand it over with ``session.bridge.spawn(session.play_scenario(sc, label))``."""
        # its gains into the Gains folder: the sliders steer the run from the gains it has
        self.form.gains.set(scenario.controller.gains)
        return await self._start([scenario], label=label)

    async def _start(self, scenarios: list[Scenario], label: str | None = None) -> list[CreatedRun]:
        """Stop what runs, and start ``scenarios`` (one, or the compare pair) as the tab's
        own live runs."""
        await self.stop_runs()
        self.reset_view()
        self._taken(scenarios[0], label)
        try:
            options = RunOptions(speed=self.pacing.start())
            runs = await self.runs.start(scenarios, options)
        except Exception:  # refused (the error is said by the bridge): Run is offered again
            self.ui.show_idle()
            raise
        self.scenarios = list(scenarios)
        await self._follow_runs(scenarios[0], runs, owned=True, label=label)
        # a run the server queued says where it stands at once, not "Running" until its
        # first status message arrives
        queued = self._queue.created(runs[0])
        self.say(queued or status.running(self.label(), pair=len(runs) > 1, plain=self.plain))
        return runs

    def _prepare_view(self, sc: Scenario, laws: list[str], label: str | None = None) -> None:
        """The scene and panels for runs of ``sc`` by ``laws`` (one, or the compare pair)."""
        self.run_label = label or wording.scenario_label(sc)
        self.run_words = label or plain.scenario_words(sc)
        self.run_scenario = sc
        self._ended_words, self._fix_words = [], ""
        self._show_details()
        self.canvas.prepare(sc, laws)
        self.demo_mode.run_played()

    async def _follow_runs(
        self, sc: Scenario, runs: Sequence[RunView], owned: bool, label: str | None = None
    ) -> None:
        self._prepare_view(sc, [r.law for r in runs], label)
        await self.live.follow(runs, owned)
        self.pacing.unpause()
        self.ui.show_running(owned)
        self.tabs.links_md.content = (
            "Run " + ", ".join(f"`{r.id}`" for r in runs) + ": downloads when it ends."
        )

    async def stop_runs(self) -> None:
        """Stop the tab's own live runs and any recording (the Stop button)."""
        for t in self.live.owned_live():
            await self.runs.cancel(t.run_id)
        await self.offer.stop()

    async def _pause(self) -> None:
        paused = await self.pacing.pause()
        if paused is None:
            return
        # the status line names the run as Run did (its "modified: ..." too) and holds no
        # time, which would stand still in it: the Sim time box has the time
        pair = len(self.tracks) > 1
        said = status.paused(self.label()) if paused else status.running(self.label(), pair, self.plain)
        self.say(said)

    def _queued(self, track: Track) -> None:  # as status messages arrive
        """A run of this tab waits for the server: say where it stands (and when it starts)."""
        said = self._queue.heard(track, self.live.first, self.label())
        if said is not None:
            self.say(said)

    def _pace(self, track: Track) -> None:  # as frames arrive
        """A demo run past its slow start: speed it up (web.pacing), and say so."""
        if self.pacing.frames(track):
            self.say(status.paced_up(self.label(), DEMO_FAST, plain=self.plain))
        self.offer.frame(track)

    async def _reset(self) -> None:
        await self.stop_runs()
        self.reset_view()
        self.form.link = None  # Reset is the preset as it ships
        self.load_preset()
        self.demo_mode.played = False
        self.say("Ready.")

    def reset_view(self) -> None:
        """The scene and panels emptied, as before a new run."""
        self.live.clear()
        self.offer.reset()
        if self.replay is not None:
            self.replay.close()
        self.replay = None
        hide_controls(self.tabs)
        self.tabs.history_md.content = ""
        self.tabs.summary.visible = False
        self.ui.share_md.content = ""
        self.canvas.clear()
        status.clear(self.ui, self.tabs)
        self._ended_words, self._fix_words = [], ""
        self._show_details()
        self.ui.show_idle()

    # --- history, watching and replay -------------------------------------------------------

    async def open_run(self, run_id: str, at: float | None = None) -> None:
        """Watch a run by id: stream it if it is live, replay it from storage if it ended
        (shown at ``at`` s; None: at its end).

        A run of a compare pair opens with its partner (the other run of its group)."""
        if not run_id:
            self.tabs.history_md.content = "Type a run id or pick a past run first."
            return
        run, group = await self.history.pair(run_id)  # NotFound -> said by the bridge
        sc = Scenario.from_record(run.scenario)  # as it ran, even a start refused since
        await self.stop_runs()
        self.reset_view()
        if any(r.live for r in group):
            await self._follow_runs(sc, group, owned=False)
            self.say(f"Watching run `{run_id}` ({self.label()}) live.")
            return
        tracks = await stored_tracks(self.runs, group)
        if not len(tracks[0].rows):
            self.tabs.history_md.content = f"Run `{run_id}` recorded no rows."
            return
        self._prepare_view(sc, [t.law for t in tracks])
        self.replay = Replay(self.bridge, self.canvas, self.tabs, tracks)
        self.ui.events_md.content = wording.event_log(tracks[0].events)
        self.replay.show(at)
        self.say(status.replay_opened(tracks, self.label(), plain=self.plain))
        self._ended_words = [status.technical_end(t) for t in tracks]
        self._show_details()
        self._show_results(tracks)
        self._offer_summary(tracks[0].run_id)

    async def _toggle_play(self) -> None:
        """Play the replay from the timeline's position at the chosen speed, or stop it."""
        if self.replay is not None:
            await self.replay.toggle_play(self.pacing.replay_speed())

    def _timeline_moved(self) -> None:
        if self.replay is not None:
            self.replay.timeline_moved()

    # --- what the live runs say -------------------------------------------------------------

    def _show_events(self) -> None:
        """The event log of the tab's first run (gain changes, pauses, speed changes)."""
        first = self.live.first
        self.ui.events_md.content = wording.event_log(first.events) if first is not None else ""

    def _maybe_done(self) -> None:
        tracks = list(self.tracks.values())
        if not self.live.all_final:  # one law of a pair has ended, the other runs on
            said = status.one_ended(tracks, self.label(), plain=self.plain)
            if said is not None:
                self.say(said)
            return
        self.ui.show_idle()
        self.pacing.ended()
        end = status.ending(tracks, self.label(), demo=self.plain)
        self._fix = end.fix
        status.show_ending(self.ui, end)
        self._ended_words = [status.technical_end(t) for t in tracks]
        self._fix_words = status.gains_text(end.fix) if end.fix else ""
        self._show_details()
        self.say(end.line)
        self._show_results(tracks)
        if tracks:
            self._offer_summary(tracks[0].run_id)
        lost = next((i for i, t in enumerate(tracks) if t.status == RunStatus.DIVERGED and len(t.rows)), None)
        if lost is not None:  # the scene shows where and what, as the panel says it
            with self.client.atomic():
                sway = tracks[lost].end_cause == EndCause.SWAY_MISMATCH
                self.scene.mark_divergence(tracks[lost].rows[-1], end.words[lost], sway=sway)

    def _show_results(self, tracks: list[Track]) -> None:
        """The Results tab, in the mode's words (demo mode: expert mode's table under Details)."""
        tabs = self.tabs
        tabs.metrics_md.content, tabs.links_md.content = status.results(tracks, self.label(), self.plain)
        tabs.details_md[-1].content = status.results_details(tracks)

    # --- sharing: links in, links out, the summary ------------------------------------------

    def _offer_summary(self, run_id: str) -> None:
        """The History tab's button to the ended run's one-page summary."""
        self.tabs.summary.content = share_words.summary_button(run_id)
        self.tabs.summary.visible = True
