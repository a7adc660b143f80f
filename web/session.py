"""One browser tab: its GUI, its scene nodes, its runs (``Session(service, loop, client)``,
and ``studies=`` the study service for its Studies tab).

A tab shows either its own live runs (Run, optionally with Compare), a run it watches by id
(live: it streams; ended: a replay), or a replay of a stored run with a timeline slider.
The session wires the pieces, each in its own module:

* ``web.panels``: the panel builders (each returns a dataclass of its handles);
* ``web.live``: the live view (follows runs, consumes their frames, draws them);
* ``web.replay``: the replay of stored runs (their history, the timeline, Play);
* ``web.coalescer``: the gain coalescer (a slider drag reaches the run as one change);
* ``web.bridge``: the thread/loop bridge, and the one locking policy: all of a tab's state
  is changed on the service's event loop; viser's callbacks only hand work to it.

Another tab of the plot panel (e.g. a Studies tab) may start a run in this tab's 3D scene
with :meth:`Session.play_scenario`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence

import viser
from pydantic import ValidationError

from server.model import ControlKind, CreatedRun, RunOptions, RunStatus, RunView
from server.service import RunService
from server.studies import StudyService
from sim_core.errors import describe
from sim_core.presets import load_preset, with_overrides
from sim_core.scenario import Gains, Scenario
from web import controls, panels, refusal, sentences, studies_tab, wording
from web.bridge import Bridge
from web.coalescer import Coalescer
from web.columns import COL
from web.live import UPDATE_HZ, Canvas, LiveView, Track
from web.replay import REPLAY_MAX_SPEED, REPLAY_ROWS, Replay
from web.runs import Runs
from web.scene import SceneView

__all__ = ["Session", "UPDATE_HZ"]

log = logging.getLogger("auv_ppc.web")

GAIN_COALESCE_S = 0.15  # slider changes within this long go to the run as one set_gains
# a typed entry is checked once typing pauses this long (a box sends every keystroke: "5000"
# arrives as 5, 50, 500, 5000, and an entry refused goes back to its value before them)
ENTRY_SETTLE_S = 0.4
HISTORY_ROWS = 30  # runs offered in the history dropdown
CAMERA_RESEND_S = (0.5, 2.0)  # after a tab connects (see Session.__init__)
# demo pacing (web.panels): the transient plays slowly enough to watch, the rest faster; a
# speed the user picks wins
DEMO_SLOW, DEMO_SLOW_UNTIL_S, DEMO_FAST = panels.DEMO_SLOW, panels.DEMO_SLOW_UNTIL_S, panels.DEMO_FAST


def fmt_entry(value: object) -> str:
    """An input's value for a sentence: 60, (1, 0.1), (-2, 2, 0)."""
    if isinstance(value, tuple):
        return "(" + ", ".join(f"{float(v):g}" for v in value) + ")"
    return f"{float(value):g}" if isinstance(value, int | float) else str(value)


def _technical_end(t: Track) -> str:
    """What happened to a track's run, in expert mode's words (sentences.status_sentence)."""
    return sentences.status_sentence(t.status, t.reason, t.t, t.law, t.margin)


def _plain_end(t: Track) -> str | None:
    """The same in demo mode's plain words (sentences.plain_end; None for an unknown cause)."""
    return sentences.plain_end(t.end_cause, t.t, t.law, t.margin)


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
    ):
        #: every call into the run service; it keeps this tab's control tokens and passes its
        #: client key (who the browser is, for the per-client quotas; None: in-process, none)
        self.runs = Runs(service, client_key)
        self.loop = loop
        self.bridge = Bridge(loop, on_error=self._say)
        self.client = client
        self.closed = False
        self.paused = False
        self._suppress = False  # set while the session itself writes inputs
        self._exact: list[float | None] = [None] * len(controls.SLIDERS)  # gain last written
        self._fix: dict | None = None  # the gains the last divergence suggested
        self._kept: dict[str, object] = {}  # input label -> its last value not refused
        self._pacing = False  # a demo run at DEMO_SLOW, to speed up at DEMO_SLOW_UNTIL_S
        self._paced_up = False  # the pacing (not the user) set DEMO_FAST
        self._played = False  # a run has played in the tab (demo mode's intro is shorter then)
        self._waiting = False  # the status line says where a queued run of the tab stands
        self.run_label = ""  # what the tab's runs are (wording.scenario_label)
        self._history: dict[str, RunView] = {}  # history dropdown label -> run
        self.replay: Replay | None = None
        self.scene = SceneView(client)

        gui = client.gui
        self.ui = panels.build_run_panel(gui, demo)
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
        self._entries = Coalescer(self.bridge, ENTRY_SETTLE_S, self._entries_settled)
        self._wire()
        self._load_preset()
        self._set_demo(demo)
        # one CI run showed no reference in view within 30 s of load (not reproduced, cause
        # unknown); in case it was the camera set as the tab connects, set it again shortly
        # after, until a run takes the camera
        for delay in CAMERA_RESEND_S:
            self.bridge.later(delay, self._settle_camera)

    def _wire(self) -> None:
        """Every GUI callback: each hands its work to the loop (web.bridge)."""
        ui, tabs, on, spawn = self.ui, self.tabs, self.bridge.handler, self.bridge.spawn
        ui.demo.on_update(on(lambda: self._set_demo(self.ui.demo.value)))
        ui.run_btn.on_click(lambda _: spawn(self._run()))
        ui.stop_btn.on_click(lambda _: spawn(self._stop()))
        ui.pause_btn.on_click(lambda _: spawn(self._pause()))
        ui.reset_btn.on_click(lambda _: spawn(self._reset()))
        ui.speed.on_update(on(self._speed_chosen))
        ui.preset.on_update(on(self._load_preset))
        ui.follow.on_update(on(lambda: setattr(self.scene, "follow", self.ui.follow.value)))
        ui.fix_btn.on_click(on(self._apply_fix))
        self.gains.reset_btn.on_click(on(self._reset_gains))
        for i, (_, h) in enumerate(self.gains.sliders):
            h.on_update(on(lambda i=i: self._gain_moved(i)))
        for i, box in enumerate(self.gains.boxes):
            box.on_update(on(lambda i=i: self._typed(f"gain {i}", i)))
        for h in self.scenario_in.entries():
            h.on_update(on(lambda h=h: self._typed(h.label, h)))
        tabs.refresh_btn.on_click(lambda _: spawn(self._refresh_history()))
        tabs.history.on_update(on(self._history_chosen))
        tabs.open_btn.on_click(lambda _: spawn(self._open(self.tabs.run_id_in.value.strip())))
        tabs.timeline.on_update(on(self._timeline_moved))
        tabs.play_btn.on_click(lambda _: spawn(self._toggle_play()))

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

    def _say(self, text: str) -> None:
        self.ui.status_md.content = text

    def _set_demo(self, on: bool) -> None:
        """Demo mode: large type, plain captions, the advanced folders and buttons hidden."""
        ui = self.ui
        ui.style.visible = on
        ui.caption.content = panels.demo_caption(self._played) if on else panels.PLAIN_CAPTION
        ui.compare.label = panels.COMPARE_PLAIN if on else panels.COMPARE_LABEL
        self.plots.set_expert(not on)
        self.studies_tab.set_demo(on)
        for caption in (self.tabs.plots_caption, self.tabs.results_caption):
            caption.visible = on
        for h in (ui.pause_btn, ui.reset_btn, self.scenario_in.folder, self.gains.folder):
            h.visible = not on
        if on and ui.preset.value != wording.PRESET_LABELS[wording.DEFAULT_PRESET] and not self.tracks:
            ui.preset.value = wording.PRESET_LABELS[wording.DEFAULT_PRESET]
        if not self.live.owned_live():  # the Speed box says what the next run starts at
            self._set_speed_value(panels.initial_speed(on))

    # --- scenario -------------------------------------------------------------------------

    def _preset_name(self) -> str:
        return self.ui.label_to_preset[self.ui.preset.value]

    def _load_preset(self) -> None:
        """The chosen preset's scenario into the inputs and the scene."""
        sc = load_preset(self._preset_name())
        inputs = self.scenario_in
        self._suppress = True
        try:
            inputs.duration.value = float(sc.duration)
            inputs.disturbance.value = "as in the scenario"
            x, y, psi = sc.initial.eta
            inputs.start.value = (float(x), float(y), float(psi))
            for axis, f in inputs.funnel.items():
                fa = getattr(sc.funnel, axis)
                f.start.value = (fa.ebar0, fa.elow0)
                f.end.value = (fa.ebar_inf, fa.elow_inf)
                f.mu.value = fa.mu
            self._set_gain_inputs(sc.controller.gains)
        finally:
            self._suppress = False
        self._kept = {h.label: h.value for h in inputs.entries()}
        self._note("")
        if not self.tracks and self.replay is None:
            self.scene.draw_reference(sc)
            self.ui.sim_time.value = 0.0

    def scenario_from_inputs(self) -> Scenario:
        """The preset with this tab's edits: duration, disturbance, funnel, gains.

        Raises pydantic's ValidationError (naming the field and its bounds) for bad values.
        """
        inputs = self.scenario_in
        over: dict = {"duration": float(inputs.duration.value), "initial.eta": list(inputs.start.value)}
        dist = controls.DISTURBANCES[inputs.disturbance.value]
        if dist is not None:
            over["disturbance"] = dist
        for axis, f in inputs.funnel.items():
            (b0, l0), (b1, l1) = f.start.value, f.end.value
            over.update(
                {
                    f"funnel.{axis}.ebar0": b0,
                    f"funnel.{axis}.elow0": l0,
                    f"funnel.{axis}.ebar_inf": b1,
                    f"funnel.{axis}.elow_inf": l1,
                    f"funnel.{axis}.mu": f.mu.value,
                }
            )
        for field, v in self.gains_from_inputs().items():
            over[f"controller.gains.{field}"] = list(v) if isinstance(v, tuple) else v
        return with_overrides(load_preset(self._preset_name()), over)

    # --- gains ------------------------------------------------------------------------

    def _set_gain_inputs(self, gains: Gains) -> None:
        was, self._suppress = self._suppress, True
        try:
            for i, ((spec, h), v) in enumerate(zip(self.gains.sliders, controls.values_from_gains(gains))):
                self._exact[i] = v
                h.value = spec.position(v)
                h.label = spec.caption(v)
                self.gains.boxes[i].value = v
        finally:
            self._suppress = was

    def gains_from_inputs(self) -> dict:
        return controls.gains_from_values(
            [spec.read(h.value, exact) for (spec, h), exact in zip(self.gains.sliders, self._exact)]
        )

    def _apply_fix(self) -> None:
        """The gains the last divergence suggested, into the sliders (the next Run uses them)."""
        fix = self._fix
        if not fix:
            return
        self._set_gain_inputs(Gains.model_validate({**self.gains_from_inputs(), **fix}))
        self.ui.fix_btn.visible = False
        self.ui.fix_md.content = ""
        self._say("Gains set: " + ", ".join(f"{k} = {v:g}" for k, v in fix.items()) + ". Press **Run**.")

    def _reset_gains(self) -> None:
        self._set_gain_inputs(Gains())
        self.coalescer.add(self.gains_from_inputs())

    def _gain_moved(self, i: int) -> None:
        if self._suppress:
            return
        spec, h = self.gains.sliders[i]
        value = spec.read(h.value, self._exact[i])
        h.label = spec.caption(value)
        self._write(self.gains.boxes[i], value)
        self._note("")
        self.coalescer.add({spec.field: self.gains_from_inputs()[spec.field]})

    def _gain_typed(self, i: int) -> None:
        """A gain typed into its box: the slider follows (clipped to its travel; the gain
        is the typed one), unless the Scenario model refuses it (the box keeps the gain)."""
        if self._suppress:
            return
        spec, h = self.gains.sliders[i]
        box, before = self.gains.boxes[i], self._exact[i]
        typed = float(box.value)
        before_position = h.value
        self._exact[i] = typed
        self._write(h, spec.position(typed))
        try:
            self.scenario_from_inputs()
        except ValidationError as exc:
            out_of_range, other = refusal.refusal(exc)
            if out_of_range:
                self._exact[i] = before
                self._write(h, before_position)
                kept = spec.read(before_position, before)
                self._write(box, kept)
                self._note(
                    f"**{spec.label} = {controls.fmt_gain(typed)} not accepted:** "
                    + "; ".join(out_of_range)
                    + f". {spec.label} stays {controls.fmt_gain(kept)}.",
                    self.gains.note,
                )
                return
            self._note("**A run would be refused:** " + "; ".join(other), self.gains.note)
        else:
            self._note("", self.gains.note)
        h.label = spec.caption(typed)
        self.coalescer.add({spec.field: self.gains_from_inputs()[spec.field]})

    # --- honest inputs: an entry the Scenario model refuses changes nothing ------------------

    def _write(self, h, value) -> None:
        """Set an input as the session (not the user): its callback ignores it."""
        was, self._suppress = self._suppress, True
        try:
            h.value = value
        finally:
            self._suppress = was

    def _note(self, text: str, where=None) -> None:
        """What the model said of the last entry, beside the inputs (``where``: that
        folder's note; None: both) and, if anything, in the status line too."""
        for note in (where,) if where is not None else (self.scenario_in.note, self.gains.note):
            note.content = text
        if text:
            self._say(text)

    def _typed(self, key: str, target) -> None:
        if not self._suppress:
            self._entries.add({key: target})

    def _entries_settled(self, entries: dict) -> None:
        for target in entries.values():
            if isinstance(target, int):
                self._gain_typed(target)
            else:
                self._entry_changed(target)

    def _entry_changed(self, h) -> None:
        """A Scenario details entry: one out of its field's range is refused (the input
        goes back to its last value, and the note says why, with the range allowed); one
        the model refuses for another reason (e.g. a start outside its funnel) stays, and
        the note says that a run would be refused."""
        if self._suppress:
            return
        try:
            self.scenario_from_inputs()
        except ValidationError as exc:
            out_of_range, other = refusal.refusal(exc)
            if out_of_range and h.label in self._kept:
                typed, kept = h.value, self._kept[h.label]
                self._write(h, kept)
                self._note(
                    f"**{h.label}: {fmt_entry(typed)} not accepted:** "
                    + "; ".join(out_of_range)
                    + f". It stays {fmt_entry(kept)}.",
                    self.scenario_in.note,
                )
                return
            self._kept[h.label] = h.value
            self._note(
                "**A run would be refused:** " + "; ".join(out_of_range + other), self.scenario_in.note
            )
            return
        self._kept[h.label] = h.value
        self._note("", self.scenario_in.note)

    def _send_gains(self, changes: dict) -> None:
        """The coalesced gain changes, to each running run of this tab."""
        if not changes:
            return
        for t in self.tracks.values():
            if t.status == RunStatus.RUNNING and t.owned:
                self.bridge.spawn(self.runs.control(t.run_id, ControlKind.SET_GAINS, changes))

    # --- run controls -----------------------------------------------------------------

    async def _run(self) -> None:
        try:
            sc = self.scenario_from_inputs()
        except ValidationError as exc:  # nothing starts: the model's own words say why
            self._say("**Cannot run:** " + "; ".join(describe(exc)))
            return
        if self.ui.compare.value:  # the pair, on the same disturbance
            await self._start([with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")])
        else:
            await self._start([sc])

    def _play_study(self, scenario: Scenario, label: str) -> None:
        """The Studies tab's "replay" and "run with these gains" (from any thread)."""
        self.bridge.spawn(self.play_scenario(scenario, label))

    async def play_scenario(self, scenario: Scenario, label: str) -> list[CreatedRun]:
        """Start ``scenario`` as this tab's live run, as Run does (the tab's own run: its
        Stop, Pause and gain sliders steer it), shown as ``label`` in the status, History
        and Results. For another tab of the plot panel (e.g. a Studies tab: "replay a
        sample live in the 3D scene"); a coroutine of the event loop: from a viser callback,
        hand it over with ``session.bridge.spawn(session.play_scenario(sc, label))``."""
        return await self._start([scenario], label=label)

    async def _start(self, scenarios: list[Scenario], label: str | None = None) -> list[CreatedRun]:
        """Stop what runs, and start ``scenarios`` (one, or the compare pair) as the tab's
        own live runs."""
        await self._stop()
        self._reset_view()
        # demo mode paces a run that starts at the demo's slow speed (the Speed box says it
        # before Run); one the user chose another speed for runs at that speed throughout
        self._pacing = bool(self.ui.demo.value) and self.ui.speed.value == DEMO_SLOW
        options = RunOptions(speed=controls.SPEEDS[self.ui.speed.value])
        runs = await self.runs.start(scenarios, options)
        await self._follow_runs(scenarios[0], runs, owned=True, label=label)
        beside = " beside the comparison law." if len(runs) > 1 else "."
        self._say(f"Running **{self.run_label}**{beside}")
        return runs

    def _prepare_view(self, sc: Scenario, laws: list[str], label: str | None = None) -> None:
        """The scene and panels for runs of ``sc`` by ``laws`` (one, or the compare pair)."""
        self.run_label = label or wording.scenario_label(sc)
        self.canvas.prepare(sc, laws)
        self._played = True
        if self.ui.demo.value:  # the intro without "Press Run": room for how the run ends
            self.ui.caption.content = panels.demo_caption(True)

    async def _follow_runs(
        self, sc: Scenario, runs: Sequence[RunView], owned: bool, label: str | None = None
    ) -> None:
        self._prepare_view(sc, [r.law for r in runs], label)
        await self.live.follow(runs, owned)
        ui = self.ui
        self.paused = False
        ui.run_btn.disabled = True
        ui.stop_btn.disabled = not owned
        ui.pause_btn.disabled = not owned
        ui.pause_btn.label = "Pause"
        self.tabs.links_md.content = (
            "Run " + ", ".join(f"`{r.id}`" for r in runs) + ": downloads when it ends."
        )

    async def _stop(self) -> None:
        for t in self.live.owned_live():
            await self.runs.cancel(t.run_id)

    async def _pause(self) -> None:
        kind = ControlKind.RESUME if self.paused else ControlKind.PAUSE
        for t in self.live.owned_live():
            try:
                await self.runs.control(t.run_id, kind)
            except Exception as exc:  # ended meanwhile
                log.info("dashboard %s: %s", kind, exc)
        self.paused = not self.paused
        ui = self.ui
        ui.pause_btn.label = "Resume" if self.paused else "Pause"
        first = self.live.first
        if first is not None and not first.final:
            self._say(
                sentences.status_sentence(
                    RunStatus.PAUSED if self.paused else RunStatus.RUNNING, None, first.t, first.law
                )
            )
        ui.pause_btn.icon = viser.Icon.PLAYER_PLAY if self.paused else viser.Icon.PLAYER_PAUSE

    def _set_speed_value(self, label: str) -> None:
        was, self._suppress = self._suppress, True
        try:
            self.ui.speed.value = label
        finally:
            self._suppress = was

    def _speed_chosen(self) -> None:
        if self._suppress:
            return
        self._pacing = self._paced_up = False  # the user's speed wins over the demo's pacing
        self.bridge.spawn(self._set_speed())

    def _queued(self, track: Track) -> None:  # as status messages arrive
        """A run of this tab waits for the server: say where it stands (and when it starts)."""
        if not track.owned or track is not self.live.first:
            return
        if track.queue is not None:
            self._waiting = True
            self._say(sentences.queue_sentence(*track.queue))
        elif self._waiting and track.status == RunStatus.RUNNING:
            self._waiting = False
            self._say(f"Running **{self.run_label}**.")

    def _pace(self, track: Track) -> None:  # as frames arrive
        """A demo run past its slow start: speed it up, and say so."""
        if not self._pacing or track.t < DEMO_SLOW_UNTIL_S or not track.owned:
            return
        self._pacing = False
        self._paced_up = True
        self._set_speed_value(DEMO_FAST)
        self.bridge.spawn(self._set_speed())
        self._say(f"Running **{self.run_label}**: the funnels have closed in, now at {DEMO_FAST}.")

    async def _set_speed(self) -> None:
        for t in self.live.owned_live():
            if t.status in (RunStatus.RUNNING, RunStatus.PAUSED):
                try:
                    await self.runs.control(t.run_id, ControlKind.SPEED, controls.SPEEDS[self.ui.speed.value])
                except Exception as exc:
                    log.info("dashboard speed: %s", exc)

    async def _reset(self) -> None:
        await self._stop()
        self._reset_view()
        self._load_preset()
        self._played = False
        self._say("Ready.")

    def _reset_view(self) -> None:
        self.live.clear()
        if self.replay is not None:
            self.replay.close()
        self.replay = None
        ui, tabs = self.ui, self.tabs
        ui.fix_btn.visible = False
        ui.fix_md.content = ""
        ui.details_folder.visible = False
        tabs.timeline.visible = False
        tabs.play_btn.visible = False
        tabs.play_btn.label = "Play replay"
        tabs.history_md.content = ""
        self.canvas.clear()
        tabs.metrics_md.content = wording.metrics_table({})
        tabs.links_md.content = ""
        ui.events_md.content = ""
        ui.run_btn.disabled = False
        ui.stop_btn.disabled = True
        ui.pause_btn.disabled = True

    # --- history, watching and replay -------------------------------------------------------

    async def _refresh_history(self) -> None:
        page = await self.runs.list_runs(0, HISTORY_ROWS)
        self._history = {wording.run_label(r): r for r in page.data}
        self.tabs.history.options = tuple(self._history) or ("(no runs yet)",)
        self.tabs.history_md.content = f"{page.count} run(s) stored; the newest {len(page.data)} listed."

    def _history_chosen(self) -> None:
        run = self._history.get(self.tabs.history.value)
        if run is not None:
            self.tabs.run_id_in.value = run.id

    async def _open(self, run_id: str) -> None:
        """Watch a run by id: stream it if it is live, replay it from storage if it ended.

        A run of a compare pair opens with its partner (the other run of its group)."""
        if not run_id:
            self.tabs.history_md.content = "Type a run id or pick a past run first."
            return
        run = await self.runs.get(run_id)  # NotFound -> said by the bridge
        group = await self.runs.group(run.group) if run.group else [run]
        group.sort(key=lambda r: r.law != "ppc")
        group = group[:2]
        sc = Scenario.from_record(run.scenario)  # as it ran, even a start refused since
        await self._stop()
        self._reset_view()
        if any(r.live for r in group):
            await self._follow_runs(sc, group, owned=False)
            self._say(f"Watching run `{run_id}` ({self.run_label}) live.")
            return
        tracks = []
        for r in group:
            stored, rows = await self.runs.series(r.id, keep=REPLAY_ROWS)
            track = Track(stored, owned=False)
            track.add(rows)  # already at most REPLAY_ROWS, read a range at a time
            track.metrics, track.final = stored.metrics, True
            track.events = [e.model_dump(mode="json") for e in stored.events]
            track.t = float(rows[-1, COL["t"]]) if len(rows) else 0.0
            tracks.append(track)
        if not len(tracks[0].rows):
            self.tabs.history_md.content = f"Run `{run_id}` recorded no rows."
            return
        self._prepare_view(sc, [t.law for t in tracks])
        self.replay = Replay(self.bridge, self.canvas, self.tabs, tracks)
        self.ui.events_md.content = wording.event_log(tracks[0].events)
        self.replay.show()
        self._say(
            "Replay of run " + ", ".join(f"`{t.run_id}`" for t in tracks) + f" ({self.run_label}): "
            "drag the timeline.\n\n" + "\n\n".join(_technical_end(t) for t in tracks)
        )
        self._show_results(tracks)

    async def _toggle_play(self) -> None:
        """Play the replay from the timeline's position at the chosen speed, or stop it."""
        if self.replay is None:
            return
        speed = controls.SPEEDS[self.ui.speed.value]
        await self.replay.toggle_play(REPLAY_MAX_SPEED if speed == "max" else float(speed))

    def _timeline_moved(self) -> None:
        if self.replay is not None:
            self.replay.timeline_moved()

    # --- what the live runs say -------------------------------------------------------------

    def _show_events(self) -> None:
        """The event log of the tab's first run (gain changes, pauses, speed changes)."""
        first = self.live.first
        self.ui.events_md.content = wording.event_log(first.events) if first is not None else ""

    def _maybe_done(self) -> None:
        if not self.live.all_final:
            self._say_one_ended()
            return
        ui = self.ui
        ui.run_btn.disabled = False
        ui.stop_btn.disabled = True
        ui.pause_btn.disabled = True
        ui.pause_btn.label = "Pause"
        self.paused = False
        self._pacing = False
        if self._paced_up and ui.demo.value:  # the next demo run starts slowly again
            self._set_speed_value(DEMO_SLOW)
        self._paced_up = False
        tracks = list(self.tracks.values())
        technical = [_technical_end(t) for t in tracks]
        plain = [_plain_end(t) for t in tracks] if ui.demo.value else []
        words = [p or w for p, w in zip(plain, technical)] if plain else list(technical)
        # demo mode: the plain sentence in the panel, the technical one folded under Details
        ui.details_md.content = "\n\n".join(technical) if plain else ""
        ui.details_folder.visible = bool(plain)
        fixes = [sentences.suggested_fix(t.end_cause) for t in tracks if t.owned]
        self._fix = next((f for f in fixes if f), None)
        # the button right under the sentence saying what went wrong, what it does under it:
        # both in view at 1280x800 in demo mode's large type
        ui.fix_md.content = sentences.fix_sentence(self._fix, plain=bool(plain)) if self._fix else ""
        ui.fix_btn.visible = self._fix is not None
        self._say("\n\n".join([f"**{self.run_label}**", *words] if self.run_label else words))
        self._show_results(tracks)
        lost = next((i for i, t in enumerate(tracks) if t.status == RunStatus.DIVERGED and len(t.rows)), None)
        if lost is not None:  # the scene shows where and what, as the panel says it
            with self.client.atomic():
                self.scene.mark_divergence(tracks[lost].rows[-1], words[lost])

    def _say_one_ended(self) -> None:
        """One law of a pair has ended while the other runs on: the status says which, why
        and when, in demo mode's plain words or the technical ones (it said "Running ...
        beside the comparison law" until the pair's end)."""
        tracks = list(self.tracks.values())
        ended = [t for t in tracks if t.final]
        going = [t for t in tracks if not t.final]
        if not ended or not going:
            return
        plain = bool(self.ui.demo.value)
        words = [(_plain_end(t) if plain else None) or _technical_end(t) for t in ended]
        names = wording.PLAIN_LAW_NAMES if plain else wording.LAW_SUBJECTS
        on = " and ".join(names.get(t.law, t.law) for t in going)
        self._say(f"Running **{self.run_label}**. " + " ".join(words) + f" {on[:1].upper()}{on[1:]} runs on.")

    def _show_results(self, tracks: list[Track]) -> None:
        table = wording.metrics_table({t.law: t.metrics or {} for t in tracks})
        self.tabs.metrics_md.content = f"**{self.run_label}**\n\n{table}" if self.run_label else table
        self.tabs.links_md.content = "  \n".join(
            f"{wording.LAW_NAMES.get(t.law, t.law)}, run `{t.run_id}`: "
            f"[CSV]({t.links.data_csv}) · [JSON]({t.links.data_json})"
            for t in tracks
        )
