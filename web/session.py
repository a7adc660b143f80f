"""One browser tab: its GUI, its scene nodes, its runs (``Session(dashboard, client)``).

viser calls GUI callbacks on its own threads; the run service lives on the FastAPI event
loop. Callbacks therefore hand coroutines to that loop (``_spawn``), and the consumer task
of a run (on that loop) updates the viser handles, at most ``UPDATE_HZ`` times a second.

A tab shows either its own live runs (Run, optionally with Compare), a run it watches by id
(live: it streams; ended: a replay), or a replay of a stored run with a timeline slider.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Coroutine, Sequence
from concurrent.futures import Future
from typing import Any

import numpy as np
import viser
from pydantic import ValidationError

from server.broker import Subscription
from server.model import (
    ControlKind,
    EndCause,
    RunLinks,
    RunOptions,
    RunStatus,
    RunView,
)
from server.protocol import EventPayload, HelloPayload, StatusPayload
from server.service import RunService
from server.studies import studies_for  # H-studies hook
from sim_core.errors import describe
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Gains, Scenario
from web import controls, studies_tab, view  # studies_tab: H-studies hook
from web.plots import PlotPanel
from web.runs import Runs
from web.scene import SceneView
from web.view import COL

log = logging.getLogger("auv_ppc.web")

UPDATE_HZ = 10.0
GAIN_COALESCE_S = 0.15  # slider changes within this long go to the run as one set_gains
HISTORY_ROWS = 30  # runs offered in the history dropdown
REPLAY_ROWS = 50_000  # a replay keeps at most this many rows (a 500 s run at 100 Hz)
CAMERA_RESEND_S = (0.5, 2.0)  # after a tab connects (see Session.__init__)
REPLAY_MAX_SPEED = 100.0  # "as fast as possible" for a replay: 100 simulated s a second
# demo pacing: the transient (the funnels closing in) plays slowly enough to watch, the rest
# faster; a speed the user picks during the run wins
DEMO_SLOW = "2x"  # the first DEMO_SLOW_UNTIL_S simulated seconds take >= 10 s of wall time
DEMO_SLOW_UNTIL_S = 20.0
DEMO_FAST = "10x"
COMPARE_LABEL = "Compare with (51)"
COMPARE_PLAIN = "Compare with the standard controller"

DEMO_CAPTION = (
    "### Watch a controller keep its promise\n"
    "Press **Run**. The blue hull is the vehicle; the pink ball is where it should be. The "
    "coloured box around the ball is the error the controller promised never to exceed: "
    "watch it shrink. Green means the vehicle is well inside, red that it is at the edge."
)
PLOTS_CAPTION = "Blue: the error. Red dashes: the bounds promised, closing in. Blue must stay between."
RESULTS_CAPTION = (
    "When the run ends, the table says how fast each error settled and how hard the controller pushed."
)
PLAIN_CAPTION = (
    "Pick a scenario and press Run. Blue hull: the vehicle; pink ball: the "
    "reference point; box: the region the errors must stay in (green inside, red at "
    "the bound). Drag a gain slider while it runs."
)
# demo mode: larger type and one big Run button in the control panel (docked left; viser
# renders this <style> into the page), the plot panel keeps its size so its plots fit
DEMO_STYLE = """<style>
[data-dock-region="left"] .mantine-Text-root, [data-dock-region="left"] label,
[data-dock-region="left"] input, [data-dock-region="left"] p,
[data-dock-region="left"] td, [data-dock-region="left"] th { font-size: 1.15rem !important; }
[data-dock-region="left"] button.mantine-Button-root { height: 3.6rem !important; }
[data-dock-region="left"] button.mantine-Button-root .mantine-Button-label {
  font-size: 1.5rem !important; font-weight: 700 !important; }
</style>"""


#: the layout at 1280x800: controls docked left, plots docked right, the scene between them
#: (1280 - 330 - 410 = 540 px of canvas, 42 %)
CONTROLS_WIDTH_PX = 330
PANEL_WIDTH_PX = 410


def place_panels(gui: viser.GuiApi, plots: viser.PanelHandle) -> None:
    """Dock the control panel left and the plot panel right, at their widths."""
    gui.main_panel.dock_left()
    gui.main_panel.set_width(CONTROLS_WIDTH_PX)
    plots.dock_right()
    plots.set_width(PANEL_WIDTH_PX)


# every mode: slider marks ("0.001") kept on one line, and the Results table's cells apart
BASE_STYLE = """<style>
.mantine-Slider-markLabel { white-space: nowrap; }
[data-dock-region] table:not(.u-legend) { border-collapse: collapse; }
[data-dock-region] table:not(.u-legend) td, [data-dock-region] table:not(.u-legend) th {
  padding: 3px 8px !important; border-bottom: 1px solid #ddd; }
</style>"""


class Track:
    """The rows received for one run, kept in chunks (no per-row array growth)."""

    def __init__(self, run: RunView, owned: bool = True):
        self.run_id, self.law, self.owned = run.id, run.law, owned
        self.links: RunLinks = run.links
        self.chunks: list[np.ndarray] = []
        self.status: RunStatus = run.status
        self.end_cause: EndCause | None = run.end_cause
        self.reason: str | None = run.reason
        self.t = 0.0
        self.metrics: dict | None = None
        self.events: list[dict] = []
        self.final = False
        self._rows: np.ndarray | None = None

    def add(self, rows: np.ndarray) -> None:
        self.chunks.append(np.asarray(rows, dtype=np.float64))
        self._rows = None

    @property
    def rows(self) -> np.ndarray:
        if self._rows is None:
            self._rows = np.concatenate(self.chunks) if self.chunks else np.zeros((0, len(COL)))
            self.chunks = [self._rows]
        return self._rows


class Session:
    def __init__(
        self,
        service: RunService,
        loop: asyncio.AbstractEventLoop,
        client: viser.ClientHandle,
        demo: bool = True,
        client_key: str | None = None,
    ):
        #: every call into the run service; it keeps this tab's control tokens and passes its
        #: client key (who the browser is, for the per-client quotas; None: in-process, none)
        self.runs = Runs(service, client_key)
        self.loop = loop
        self.client = client
        self.tracks: dict[str, Track] = {}
        self.tasks: list[asyncio.Task] = []
        self.replay: dict | None = None  # {"tracks": [Track], "player": its Play task or None}
        self.paused = False
        self.closed = False
        self.duration = 1.0
        self._last_draw = 0.0
        self._draw_lock = threading.RLock()
        self._suppress = False  # set while the session itself writes inputs
        self._pending_gains: dict = {}
        self._pending_lock = threading.Lock()
        self._flush_scheduled = False
        self._replay_scheduled = False
        self._exact: list[float | None] = [None] * len(controls.SLIDERS)  # gain last written
        self._fix: dict | None = None  # the gains the last divergence suggested
        self._pacing = False  # a demo run at DEMO_SLOW, to speed up at DEMO_SLOW_UNTIL_S
        self.run_label = ""  # what the tab's runs are (view.scenario_label)
        self._history: dict[str, RunView] = {}  # history dropdown label -> run
        self.scene = SceneView(client)
        self._studies = (studies_for(service), client_key)  # H-studies hook: the Studies tab's service
        self._build_gui(demo)
        self._load_preset()
        self._set_demo(demo)
        # one CI run showed no reference in view within 30 s of load (not reproduced, cause
        # unknown); in case it was the camera set as the tab connects, set it again shortly
        # after, until a run takes the camera
        for delay in CAMERA_RESEND_S:
            self.loop.call_soon_threadsafe(self.loop.call_later, delay, self._settle_camera)

    # --- plumbing ---------------------------------------------------------------------

    def _settle_camera(self) -> None:  # on the event loop
        if self.closed or self.tracks or self.replay is not None or not self.follow.value:
            return
        with self._draw_lock:
            self.scene.look_at_start()

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        """Run ``coro`` on the server's event loop (from a viser callback thread)."""
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)

        def done(f: Future[None]) -> None:
            exc = f.exception()
            if exc is not None:
                log.warning("dashboard action failed: %r", exc)
                self._say(f"**Error:** {getattr(exc, 'detail', None) or exc}")

        fut.add_done_callback(done)

    def close(self) -> None:
        self.closed = True
        self.studies_tab.close()  # H-studies hook
        owned = [t for t in self.tracks.values() if not t.final and t.owned]
        for task in self.tasks:
            self.loop.call_soon_threadsafe(task.cancel)
        for t in owned:  # a tab that goes away stops its own runs (not those it watches)
            asyncio.run_coroutine_threadsafe(self._cancel(t.run_id), self.loop)

    def _play_study(self, sc: Scenario, label: str) -> None:
        """H-studies hook: the Studies tab plays a sample or tuned gains as this tab's live run
        (by H-split's Session.play_scenario once merged; until then, as Run does)."""
        play = getattr(self, "play_scenario", None)
        if play is not None:
            result = play(sc, label)
            if asyncio.iscoroutine(result):
                self._spawn(result)
            return

        async def run() -> None:
            await self._stop()
            self._reset_view()
            runs = await self.runs.start([sc], RunOptions(speed=controls.SPEEDS[self.speed.value]))
            await self._follow_runs(sc, runs, owned=True)
            self._say(f"Running **{label}**.")

        self._spawn(run())

    async def _cancel(self, run_id: str) -> None:
        await self.runs.cancel(run_id)

    def _say(self, text: str) -> None:
        self.status_md.content = text

    # --- GUI --------------------------------------------------------------------------

    def _build_gui(self, demo: bool) -> None:
        gui = self.client.gui
        gui.configure_theme(dark_mode=False, show_logo=False)
        self.demo = gui.add_checkbox(
            "Demo mode", demo, hint="large type, plain captions, one big Run button; off shows every control"
        )
        gui.add_html(BASE_STYLE)
        self.style = gui.add_html(DEMO_STYLE, visible=demo)
        with gui.add_folder("Run"):
            self.caption = gui.add_markdown(DEMO_CAPTION if demo else PLAIN_CAPTION)
            names = [n for n in view.PRESET_LABELS if n in preset_names()]
            self.preset = gui.add_dropdown(
                "Scenario",
                tuple(view.PRESET_LABELS[n] for n in names),
                initial_value=view.PRESET_LABELS[view.DEFAULT_PRESET],
            )
            self._label_to_preset = {view.PRESET_LABELS[n]: n for n in names}
            self.run_btn = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.pause_btn = gui.add_button("Pause", disabled=True, icon=viser.Icon.PLAYER_PAUSE)
            self.stop_btn = gui.add_button("Stop", disabled=True, color="red", icon=viser.Icon.PLAYER_STOP)
            self.reset_btn = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.speed = gui.add_dropdown(
                "Speed", tuple(controls.SPEEDS), initial_value="10x", hint="simulated seconds per second"
            )
            self.compare = gui.add_checkbox(
                "Compare with (51)",
                False,
                hint="run the comparison law beside the paper's law, on the same disturbance",
            )
            self.follow = gui.add_checkbox("Follow camera", True, hint="off: a free camera")
            self.sim_time = gui.add_number("Sim time (s)", 0.0, disabled=True, step=0.01)
            self.progress = gui.add_progress_bar(0.0)
            self.status_md = gui.add_markdown("Ready.")
            self.events_md = gui.add_markdown("")
            self.fix_btn = gui.add_button(
                "Try the fix",
                visible=False,
                color="orange",
                icon=viser.Icon.TOOL,
                hint="set the smallest gain change that holds both cases",
            )
            self.details_folder = gui.add_folder("Details", expand_by_default=False, visible=False)
            with self.details_folder:
                self.details_md = gui.add_markdown("")
        self.scenario_folder = gui.add_folder("Scenario details", expand_by_default=False)
        with self.scenario_folder:
            self._build_scenario_inputs()
        self.gains_folder = gui.add_folder("Gains", expand_by_default=False)
        with self.gains_folder:
            gui.add_markdown(
                "Marks: the paper's value (Section 4.1). Sliders with a value in "
                "their name move on a log scale (their box shows log10)."
            )
            self.gain_inputs = self._build_gains()
            self.reset_gains_btn = gui.add_button("Reset to paper")

        # the plot panel, docked right: the funnels first, the rest one click away in tabs
        panel = gui.add_panel()
        funnels = panel.add_tab("Funnels", viser.Icon.CHART_LINE)
        signals = panel.add_tab("Signals", viser.Icon.WAVE_SINE)
        with funnels:
            self.plots_caption = gui.add_markdown(PLOTS_CAPTION, visible=demo)
        self.plots = PlotPanel(gui, funnels, signals)
        with panel.add_tab("Results", viser.Icon.TABLE):
            self.results_caption = gui.add_markdown(RESULTS_CAPTION, visible=demo)
            self.metrics_md = gui.add_markdown(view.metrics_table({}))
            self.links_md = gui.add_markdown("")
        self.history_tab = panel.add_tab("History", viser.Icon.HISTORY)
        with self.history_tab:
            self.history = gui.add_dropdown("Past run", ("(press Refresh)",))
            self.refresh_btn = gui.add_button("Refresh", icon=viser.Icon.REFRESH)
            self.run_id_in = gui.add_text("Run id", "", hint="a run's id, from this list or the API")
            self.open_btn = gui.add_button(
                "Open", icon=viser.Icon.PLAYER_TRACK_NEXT, hint="watch it live, or replay it if it has ended"
            )
            self.timeline = gui.add_slider(
                "Timeline (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, visible=False
            )
            self.play_btn = gui.add_button(
                "Play replay",
                icon=viser.Icon.PLAYER_PLAY,
                visible=False,
                hint="play the replay from the timeline, at the Speed above",
            )
            self.history_md = gui.add_markdown("")
        # H-studies hook (issue 11 item 8): the Studies tab, in the plot panel's tab group
        self.studies_tab = studies_tab.build(
            gui, panel, self._studies[0], self.loop, self._play_study, self._studies[1]
        )
        place_panels(gui, panel)

        self.demo.on_update(lambda _: self._set_demo(self.demo.value))
        self.run_btn.on_click(lambda _: self._spawn(self._run()))
        self.stop_btn.on_click(lambda _: self._spawn(self._stop()))
        self.pause_btn.on_click(lambda _: self._spawn(self._pause()))
        self.reset_btn.on_click(lambda _: self._spawn(self._reset()))
        self.speed.on_update(lambda _: self._speed_chosen())
        self.preset.on_update(lambda _: self._load_preset())
        self.follow.on_update(lambda _: setattr(self.scene, "follow", self.follow.value))
        self.reset_gains_btn.on_click(lambda _: self._reset_gains())
        self.fix_btn.on_click(lambda _: self._apply_fix())
        self.refresh_btn.on_click(lambda _: self._spawn(self._refresh_history()))
        self.history.on_update(lambda _: self._history_chosen())
        self.open_btn.on_click(lambda _: self._spawn(self._open(self.run_id_in.value.strip())))
        self.timeline.on_update(lambda _: self._timeline_moved())
        self.play_btn.on_click(lambda _: self._spawn(self._toggle_play()))

    def _build_scenario_inputs(self) -> None:
        gui = self.client.gui
        self.duration_in = gui.add_number("Duration (s)", 60.0, min=1.0, max=3600.0, step=1.0)
        self.disturbance = gui.add_dropdown("Disturbance", tuple(controls.DISTURBANCES))
        self.funnel_in = {}
        for axis in controls.FUNNEL_AXES:
            unit = "rad" if axis == "psi" else "m"
            start = gui.add_vector2(
                f"e_{axis} at t=0 ({unit})",
                (1.0, 1.0),
                min=(0.001, 0.001),
                max=(1000.0, 1000.0),
                step=0.01,
                hint=f"(upper, lower) bound of e_{axis} at t = 0",
            )
            end = gui.add_vector2(
                f"e_{axis} final ({unit})",
                (0.1, 0.1),
                min=(0.001, 0.001),
                max=(1000.0, 1000.0),
                step=0.001,
                hint=f"(upper, lower) bound of e_{axis} as t grows",
            )
            mu = gui.add_number(f"e_{axis} decay (1/s)", 0.1, min=0.0, max=100.0, step=0.01)
            self.funnel_in[axis] = (start, end, mu)

    def _build_gains(self) -> list:
        gui = self.client.gui
        inputs = []
        for i, spec in enumerate(controls.SLIDERS):
            lo, hi = spec.bounds
            h = gui.add_slider(
                spec.caption(spec.paper),
                min=lo,
                max=hi,
                step=spec.step,
                initial_value=spec.position(spec.paper),
                marks=spec.marks(),
            )
            h.on_update(lambda _, i=i: self._gain_moved(i))
            inputs.append((spec, h))
        return inputs

    def _set_demo(self, on: bool) -> None:
        """Demo mode: large type, plain captions, the advanced folders and buttons hidden."""
        self.style.visible = on
        self.studies_tab.set_demo(on)  # H-studies hook
        self.caption.content = DEMO_CAPTION if on else PLAIN_CAPTION
        self.compare.label = COMPARE_PLAIN if on else COMPARE_LABEL
        for caption in (self.plots_caption, self.results_caption):
            caption.visible = on
        for h in (
            self.pause_btn,
            self.reset_btn,
            self.scenario_folder,
            self.gains_folder,
        ):
            h.visible = not on
        if on and self.preset.value != view.PRESET_LABELS[view.DEFAULT_PRESET] and not self.tracks:
            self.preset.value = view.PRESET_LABELS[view.DEFAULT_PRESET]

    # --- scenario -------------------------------------------------------------------------

    def _preset_name(self) -> str:
        return self._label_to_preset[self.preset.value]

    def _load_preset(self) -> None:
        """The chosen preset's scenario into the inputs and the scene."""
        sc = load_preset(self._preset_name())
        self._suppress = True
        try:
            self.duration_in.value = float(sc.duration)
            self.disturbance.value = "as in the scenario"
            for axis, (start, end, mu) in self.funnel_in.items():
                fa = getattr(sc.funnel, axis)
                start.value = (fa.ebar0, fa.elow0)
                end.value = (fa.ebar_inf, fa.elow_inf)
                mu.value = fa.mu
            self._set_gain_inputs(sc.controller.gains)
        finally:
            self._suppress = False
        if not self.tracks and self.replay is None:
            with self._draw_lock:
                self.scene.draw_reference(sc)
            self.sim_time.value = 0.0

    def scenario_from_inputs(self) -> Scenario:
        """The preset with this tab's edits: duration, disturbance, funnel, gains.

        Raises pydantic's ValidationError (naming the field and its bounds) for bad values.
        """
        over: dict = {"duration": float(self.duration_in.value)}
        dist = controls.DISTURBANCES[self.disturbance.value]
        if dist is not None:
            over["disturbance"] = dist
        for axis, (start, end, mu) in self.funnel_in.items():
            (b0, l0), (b1, l1) = start.value, end.value
            over.update(
                {
                    f"funnel.{axis}.ebar0": b0,
                    f"funnel.{axis}.elow0": l0,
                    f"funnel.{axis}.ebar_inf": b1,
                    f"funnel.{axis}.elow_inf": l1,
                    f"funnel.{axis}.mu": mu.value,
                }
            )
        for field, v in self.gains_from_inputs().items():
            over[f"controller.gains.{field}"] = list(v) if isinstance(v, tuple) else v
        return with_overrides(load_preset(self._preset_name()), over)

    # --- gains ------------------------------------------------------------------------

    def _set_gain_inputs(self, gains: Gains) -> None:
        was, self._suppress = self._suppress, True
        try:
            for i, ((spec, h), v) in enumerate(zip(self.gain_inputs, controls.values_from_gains(gains))):
                self._exact[i] = v
                h.value = spec.position(v)
                h.label = spec.caption(v)
        finally:
            self._suppress = was

    def gains_from_inputs(self) -> dict:
        return controls.gains_from_values(
            [spec.read(h.value, exact) for (spec, h), exact in zip(self.gain_inputs, self._exact)]
        )

    def _apply_fix(self) -> None:
        """The gains the last divergence suggested, into the sliders (the next Run uses them)."""
        fix = self._fix
        if not fix:
            return
        self._set_gain_inputs(Gains.model_validate({**self.gains_from_inputs(), **fix}))
        self.fix_btn.visible = False
        self._say("Gains set: " + ", ".join(f"{k} = {v:g}" for k, v in fix.items()) + ". Press **Run**.")

    def _reset_gains(self) -> None:
        self._set_gain_inputs(Gains())
        self._gain_changed("*")

    def _gain_moved(self, i: int) -> None:
        if self._suppress:
            return
        spec, h = self.gain_inputs[i]
        h.label = spec.caption(spec.read(h.value, self._exact[i]))
        self._gain_changed(spec.field)

    def _gain_changed(self, field: str) -> None:
        """A slider moved: coalesce the changes of the next GAIN_COALESCE_S, then send them.

        Dragging a slider fires an update per step; one set_gains per drag burst keeps the
        run's event log (bounded per run) readable and the worker's control pipe quiet.
        """
        gains = self.gains_from_inputs()
        changes = gains if field == "*" else {field: gains[field]}
        with self._pending_lock:
            self._pending_gains.update(changes)
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
        self.loop.call_soon_threadsafe(self.loop.call_later, GAIN_COALESCE_S, self._flush_gains)

    def _flush_gains(self) -> None:  # on the event loop
        with self._pending_lock:
            changes, self._pending_gains = self._pending_gains, {}
            self._flush_scheduled = False
        for t in self.tracks.values():
            if t.status == RunStatus.RUNNING and t.owned:
                task = self.loop.create_task(self.runs.control(t.run_id, ControlKind.SET_GAINS, changes))
                task.add_done_callback(self._report_failure)

    def _report_failure(self, fut) -> None:
        if not fut.cancelled() and fut.exception() is not None:
            exc = fut.exception()
            self._say(f"**Error:** {getattr(exc, 'detail', None) or exc}")

    # --- run controls -----------------------------------------------------------------

    async def _run(self) -> None:
        try:
            sc = self.scenario_from_inputs()
        except ValidationError as exc:
            self._say("**Cannot run:** " + "; ".join(describe(exc)))
            return
        await self._stop()
        self._reset_view()
        self._pacing = bool(self.demo.value)
        if self._pacing:
            self._set_speed_value(DEMO_SLOW)
        options = RunOptions(speed=controls.SPEEDS[self.speed.value])
        if self.compare.value:
            runs = await self.runs.start(
                [with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")], options
            )
        else:
            runs = await self.runs.start([sc], options)
        await self._follow_runs(sc, runs, owned=True)
        beside = " beside the comparison law." if len(runs) > 1 else "."
        self._say(f"Running **{self.run_label}**{beside}")

    def _prepare_view(self, sc: Scenario, laws: list[str]) -> None:
        """The scene and panels for runs of ``sc`` by ``laws`` (one, or the compare pair)."""
        self.duration = sc.duration
        self.run_label = view.scenario_label(sc)
        with self._draw_lock:
            self.scene.draw_reference(sc)
            self.scene.show_laws(laws)
            self.plots.compare(len(laws) == 2)

    async def _follow_runs(self, sc: Scenario, runs: Sequence[RunView], owned: bool) -> None:
        self._prepare_view(sc, [r.law for r in runs])
        for run in runs:
            track = Track(run, owned)
            self.tracks[run.id] = track
            sub = await self.runs.subscribe(run.id)
            self.tasks.append(asyncio.create_task(self._consume(track, sub)))
        self.paused = False
        self.run_btn.disabled = True
        self.stop_btn.disabled = not owned
        self.pause_btn.disabled = not owned
        self.pause_btn.label = "Pause"
        self.links_md.content = "Run " + ", ".join(f"`{r.id}`" for r in runs) + ": downloads when it ends."

    async def _stop(self) -> None:
        for t in list(self.tracks.values()):
            if not t.final and t.owned:
                await self._cancel(t.run_id)

    async def _pause(self) -> None:
        kind = ControlKind.RESUME if self.paused else ControlKind.PAUSE
        for t in self.tracks.values():
            if not t.final and t.owned:
                try:
                    await self.runs.control(t.run_id, kind)
                except Exception as exc:  # ended meanwhile
                    log.info("dashboard %s: %s", kind, exc)
        self.paused = not self.paused
        self.pause_btn.label = "Resume" if self.paused else "Pause"
        first = next(iter(self.tracks.values()), None)
        if first is not None and not first.final:
            self._say(
                view.status_sentence(
                    RunStatus.PAUSED if self.paused else RunStatus.RUNNING, None, first.t, first.law
                )
            )
        self.pause_btn.icon = viser.Icon.PLAYER_PLAY if self.paused else viser.Icon.PLAYER_PAUSE

    def _set_speed_value(self, label: str) -> None:
        was, self._suppress = self._suppress, True
        try:
            self.speed.value = label
        finally:
            self._suppress = was

    def _speed_chosen(self) -> None:
        if self._suppress:
            return
        self._pacing = False  # the user's speed wins over the demo's pacing
        self._spawn(self._set_speed())

    def _pace(self, track: Track) -> None:  # on the event loop, as frames arrive
        """A demo run past its slow start: speed it up, and say so."""
        if not self._pacing or track.t < DEMO_SLOW_UNTIL_S or not track.owned:
            return
        self._pacing = False
        self._set_speed_value(DEMO_FAST)
        self.loop.create_task(self._set_speed())
        self._say(f"Running **{self.run_label}**: the funnels have closed in, now at {DEMO_FAST}.")

    async def _set_speed(self) -> None:
        for t in self.tracks.values():
            if not t.final and t.owned and t.status in (RunStatus.RUNNING, RunStatus.PAUSED):
                try:
                    await self.runs.control(t.run_id, ControlKind.SPEED, controls.SPEEDS[self.speed.value])
                except Exception as exc:
                    log.info("dashboard speed: %s", exc)

    async def _reset(self) -> None:
        await self._stop()
        self._reset_view()
        self._load_preset()
        self._say("Ready.")

    def _reset_view(self) -> None:
        for task in self.tasks:
            task.cancel()
        self.tasks.clear()
        self.tracks.clear()
        self.replay = None
        self.fix_btn.visible = False
        self.details_folder.visible = False
        self.timeline.visible = False
        self.play_btn.visible = False
        self.play_btn.label = "Play replay"
        self.history_md.content = ""
        with self._draw_lock:
            self.scene.clear_runs()
            self.plots.clear()
        self.sim_time.value = 0.0
        self.progress.value = 0.0
        self.metrics_md.content = view.metrics_table({})
        self.links_md.content = ""
        self.events_md.content = ""
        self.run_btn.disabled = False
        self.stop_btn.disabled = True
        self.pause_btn.disabled = True

    # --- history, watching and replay -------------------------------------------------------

    async def _refresh_history(self) -> None:
        page = await self.runs.list_runs(0, HISTORY_ROWS)
        self._history = {view.run_label(r): r for r in page.data}
        self.history.options = tuple(self._history) or ("(no runs yet)",)
        self.history_md.content = f"{page.count} run(s) stored; the newest {len(page.data)} listed."

    def _history_chosen(self) -> None:
        run = self._history.get(self.history.value)
        if run is not None:
            self.run_id_in.value = run.id

    async def _open(self, run_id: str) -> None:
        """Watch a run by id: stream it if it is live, replay it from storage if it ended.

        A run of a compare pair opens with its partner (the other run of its group)."""
        if not run_id:
            self.history_md.content = "Type a run id or pick a past run first."
            return
        run = await self.runs.get(run_id)  # NotFound -> said by _spawn
        group = await self.runs.group(run.group) if run.group else [run]
        group.sort(key=lambda r: r.law != "ppc")
        group = group[:2]
        sc = Scenario.model_validate(run.scenario)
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
            self.history_md.content = f"Run `{run_id}` recorded no rows."
            return
        self._prepare_view(sc, [t.law for t in tracks])
        self.replay = {"tracks": tracks}
        self.events_md.content = view.event_log(tracks[0].events)
        t_end = max(t.t for t in tracks)
        self._suppress = True
        try:
            self.timeline.max = max(t_end, 0.01)
            self.timeline.value = t_end
        finally:
            self._suppress = False
        self.timeline.visible = True
        self.play_btn.visible = True
        self._replay_draw()
        self._say(
            "Replay of run " + ", ".join(f"`{t.run_id}`" for t in tracks) + f" ({self.run_label}): "
            "drag the timeline.\n\n"
            + "\n\n".join(view.status_sentence(t.status, t.reason, t.t, t.law) for t in tracks)
        )
        self._show_results(tracks)

    async def _toggle_play(self) -> None:
        """Play the replay from the timeline's position at the chosen speed, or stop it."""
        replay = self.replay
        if replay is None:
            return
        if replay.get("player") is not None:
            replay["player"].cancel()
            return
        if self.timeline.value >= self.timeline.max - 1e-9:
            self.timeline.value = 0.0  # at the end: play from the start
        speed = controls.SPEEDS[self.speed.value]
        speed = REPLAY_MAX_SPEED if speed == "max" else float(speed)
        replay["player"] = asyncio.current_task()
        self.play_btn.label = "Pause replay"
        last = time.monotonic()
        try:
            while self.replay is replay and self.timeline.value < self.timeline.max:
                await asyncio.sleep(1.0 / UPDATE_HZ)
                now = time.monotonic()
                t = min(self.timeline.max, self.timeline.value + speed * (now - last))
                last = now
                self.timeline.value = round(t, 2)  # draws, through the timeline's callback
        except asyncio.CancelledError:
            pass
        finally:
            replay["player"] = None
            if self.replay is replay:
                self.play_btn.label = "Play replay"

    def _timeline_moved(self) -> None:
        """A drag fires an update per step: draw the newest position, at most UPDATE_HZ."""
        if self.replay is None or self._suppress:
            return
        with self._pending_lock:
            if self._replay_scheduled:
                return
            self._replay_scheduled = True
        self.loop.call_soon_threadsafe(self.loop.call_later, 1.0 / UPDATE_HZ, self._replay_tick)

    def _replay_tick(self) -> None:  # on the event loop
        with self._pending_lock:
            self._replay_scheduled = False
        self._replay_draw()

    def _replay_draw(self) -> None:
        """Draw the replay at the timeline's time: poses, trails to then, plots, funnel."""
        replay = self.replay
        if replay is None or self._suppress:
            return
        t_sel = float(self.timeline.value)
        with self._draw_lock, self.client.atomic():
            cut = []
            for track in replay["tracks"]:
                rows = track.rows
                i = int(np.searchsorted(rows[:, COL["t"]], t_sel, side="right"))
                part = rows[: max(1, i)]
                cut.append(part)
                self.scene.pose(track.law, part[-1])
                self.scene.replace_trail(track.law, part)
            self._show_state(cut[0], cut[1] if len(cut) > 1 else None, float(cut[0][-1, COL["t"]]), t_sel)

    # --- streaming --------------------------------------------------------------------

    async def _consume(self, track: Track, sub: Subscription) -> None:
        try:
            async for msg in sub:
                if self.closed:
                    return
                payload = msg.payload
                if msg.is_frames and len(msg.frame_rows):
                    rows = msg.frame_rows
                    track.add(rows)
                    track.t = float(msg.t_sim if msg.t_sim is not None else rows[-1, COL["t"]])
                    self._pace(track)
                    if track.status == RunStatus.QUEUED:
                        track.status = RunStatus.RUNNING
                elif isinstance(payload, StatusPayload):
                    track.status, track.end_cause = payload.status, payload.end_cause
                    track.reason = payload.reason
                    if payload.metrics is not None:
                        track.metrics = payload.metrics
                    track.final = track.final or payload.final
                elif isinstance(payload, HelloPayload):
                    track.status = payload.status
                    track.events = [e.model_dump(mode="json") for e in payload.events]
                    self._show_events()
                elif isinstance(payload, EventPayload):
                    track.events.append(payload.event.model_dump(mode="json"))
                    self._show_events()
                now = time.monotonic()
                if track.final or now - self._last_draw >= 1.0 / UPDATE_HZ:
                    self._last_draw = now
                    self._draw()
                if track.final:
                    break
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("dashboard: stream of run %s failed", track.run_id)
        finally:
            track.final = track.final or not track.status.live
            if not self.closed and self.tracks.get(track.run_id) is track:
                self._draw()
                self._maybe_done()

    def _show_events(self) -> None:
        """The event log of the tab's first run (gain changes, pauses, speed changes)."""
        first = next(iter(self.tracks.values()), None)
        self.events_md.content = view.event_log(first.events) if first is not None else ""

    def _maybe_done(self) -> None:
        if not self.tracks or not all(t.final for t in self.tracks.values()):
            return
        self.run_btn.disabled = False
        self.stop_btn.disabled = True
        self.pause_btn.disabled = True
        self.pause_btn.label = "Pause"
        self.paused = False
        self._pacing = False
        tracks = list(self.tracks.values())
        technical = [view.status_sentence(t.status, t.reason, t.t, t.law) for t in tracks]
        plain = [view.plain_end(t.end_cause, t.t, t.law) for t in tracks] if self.demo.value else []
        words = [p or w for p, w in zip(plain, technical)] if plain else list(technical)
        # demo mode: the plain sentence in the panel, the technical one folded under Details
        self.details_md.content = "\n\n".join(technical) if plain else ""
        self.details_folder.visible = bool(plain)
        fixes = [view.suggested_fix(t.end_cause) for t in tracks if t.owned]
        self._fix = next((f for f in fixes if f), None)
        if self._fix:
            words.append(view.fix_sentence(self._fix))
        self.fix_btn.visible = self._fix is not None
        self._say("\n\n".join([f"**{self.run_label}**", *words] if self.run_label else words))
        self._show_results(tracks)
        lost = next((i for i, t in enumerate(tracks) if t.status == RunStatus.DIVERGED and len(t.rows)), None)
        if lost is not None:  # the scene shows where and what, as the panel says it
            with self._draw_lock, self.client.atomic():
                self.scene.mark_divergence(tracks[lost].rows[-1], words[lost])

    def _show_results(self, tracks: list[Track]) -> None:
        table = view.metrics_table({t.law: t.metrics or {} for t in tracks})
        self.metrics_md.content = f"**{self.run_label}**\n\n{table}" if self.run_label else table
        self.links_md.content = "  \n".join(
            f"{view.LAW_NAMES.get(t.law, t.law)}, run `{t.run_id}`: "
            f"[CSV]({t.links.data_csv}) · [JSON]({t.links.data_json})"
            for t in tracks
        )

    def _draw(self) -> None:
        """The live state: poses, new trail chunks, the funnel, the plots, time and progress.

        A run that ends keeps its last state in the scene."""
        tracks = list(self.tracks.values())
        if not tracks:
            return
        main = tracks[0]
        with self._draw_lock, self.client.atomic():
            for track in tracks:
                rows = track.rows
                if len(rows):
                    self.scene.pose(track.law, rows[-1])
                    self.scene.append_trail(track.law, rows)
            rows = main.rows
            if not len(rows):
                return
            self._show_state(rows, tracks[1].rows if len(tracks) > 1 else None, main.t, main.t)

    def _show_state(self, rows: np.ndarray, other: np.ndarray | None, t: float, t_progress: float) -> None:
        """The reference point, funnel and camera at the last of ``rows``, the panels, the
        simulated time ``t`` and the progress at ``t_progress`` (a replay: the timeline's)."""
        self.scene.reference_at(rows[-1])
        self.plots.update(rows, other)
        self.sim_time.value = round(t, 2)
        self.progress.value = float(min(100.0, 100.0 * t_progress / max(self.duration, 1e-9)))
