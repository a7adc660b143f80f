"""The panels of a tab: one builder per panel, each returning its handles (a dataclass).

The builders only add GUI elements; what the elements do is wired by ``web.session.Session``
(the run panel's buttons say, by ``RunPanel.show_running`` and ``show_idle``, whether runs of
the tab play).
The layout at 1280x800: the control panel docked left (``RunPanel``, ``ScenarioInputs``,
``GainInputs``), the plot panel docked right (``PlotTabs``: the funnels first, the rest one
click away in tabs), the 3D scene between them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import viser

from sim_core.presets import preset_names
from web import controls, wording
from web.controls import GainSlider
from web.plots import PlotPanel, SpeedReadout

DEMO_CAPTION = (
    "### Watch a controller keep its promise\n"
    "Press **Run**. The blue hull is the vehicle; the pink ball is where it should be. The "
    "coloured box around the ball is the error the controller promised never to exceed: "
    "watch it shrink. Green means the vehicle is well inside, red that it is at the edge."
)
#: the same, once a run has played in the tab: what the scene shows, without "Press Run",
#: so that a run's ending and its Try-the-fix button fit the panel at 1280x800
DEMO_CAPTION_PLAYED = (
    "### Watch a controller keep its promise\n"
    "Blue hull: the vehicle. Pink ball: where it should be. Coloured box: the error promised "
    "never to be exceeded (green inside, red at the edge)."
)


def demo_caption(played: bool) -> str:
    """Demo mode's intro: the whole of it before the tab's first run, shorter after it."""
    return DEMO_CAPTION_PLAYED if played else DEMO_CAPTION


PLOTS_CAPTION = "Blue: the error. Red dashes: the bounds promised, closing in. Blue must stay between."
RESULTS_CAPTION = (
    "When the run ends, the table says how fast each error settled and how hard the controller pushed."
)
PLAIN_CAPTION = (
    "Pick a scenario and press Run. Blue hull: the vehicle; pink ball: the "
    "reference point; box: the region the errors must stay in (green inside, red at "
    "the bound). Drag a gain slider while it runs."
)
COMPARE_LABEL = "Compare with the standard controller (eq. 51)"
COMPARE_PLAIN = "Compare with the standard controller"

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

# every mode: slider marks ("0.001") kept on one line, and the Results table's cells apart
# and the gain sliders' own number box hidden (it holds the slider's position, log10 of the gain
# on a log slider): the box under each slider holds the gain itself; the plot panel's five tabs
# (icon and word each) kept on one row at 1280x800 by a narrower padding (viser's is 0.9em a
# side, and its 410 px panel then wraps "Studies" onto a second row)
BASE_STYLE = """<style>
.mantine-Slider-markLabel { white-space: nowrap; }
[data-dock-region="left"] .mantine-Slider-root + .mantine-NumberInput-root { display: none !important; }
[data-dock-region] table:not(.u-legend) { border-collapse: collapse; }
[data-dock-region] table:not(.u-legend) td, [data-dock-region] table:not(.u-legend) th {
  padding: 3px 8px !important; border-bottom: 1px solid #ddd; }
[data-dock-tab] { padding: 0 0.55em !important; }
[data-dock-tab] > div:first-child { margin-right: 0.3em !important; }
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


@dataclass
class RunPanel:
    """The top of the control panel: mode, scenario, the run's buttons, its time and words."""

    demo: viser.GuiCheckboxHandle
    style: viser.GuiHtmlHandle
    caption: viser.GuiMarkdownHandle
    preset: viser.GuiDropdownHandle[str]
    label_to_preset: dict[str, str]
    run_btn: viser.GuiButtonHandle
    pause_btn: viser.GuiButtonHandle
    stop_btn: viser.GuiButtonHandle
    reset_btn: viser.GuiButtonHandle
    speed: viser.GuiDropdownHandle[str]
    speed_readout: SpeedReadout
    compare: viser.GuiCheckboxHandle
    follow: viser.GuiCheckboxHandle
    sim_time: viser.GuiNumberHandle[float]
    progress: Any  # a progress bar handle (viser 1.1 does not export its class)
    status_md: viser.GuiMarkdownHandle
    events_md: viser.GuiMarkdownHandle
    fix_btn: viser.GuiButtonHandle
    fix_md: viser.GuiMarkdownHandle
    details_folder: viser.GuiFolderHandle
    details_md: viser.GuiMarkdownHandle
    share_btn: viser.GuiButtonHandle
    share_md: viser.GuiMarkdownHandle

    def show_running(self, owned: bool) -> None:
        """Runs play in the tab: Run waits for them; Stop and Pause steer the tab's own."""
        self.run_btn.disabled = True
        self.stop_btn.disabled = not owned
        self.pause_btn.disabled = not owned

    def show_idle(self) -> None:
        """No run plays in the tab: Run is offered, Stop and Pause are not."""
        self.run_btn.disabled = False
        self.stop_btn.disabled = True
        self.pause_btn.disabled = True


def signed_in_text(user: str | None) -> str:
    """The line that says who the tab is signed in as (a user of the users file,
    :mod:`server.users`); empty for anyone else (a shared token, an open server)."""
    if user is None:
        return ""
    shown = "".join("\\" + c if c in "\\`*_{}[]()#+-.!<>|" else c for c in user)
    return f"Signed in as **{shown}**"


def build_signed_in(gui: viser.GuiApi, user: str | None) -> viser.GuiMarkdownHandle:
    """The "Signed in as NAME" line at the top of the panel (hidden without a user)."""
    return gui.add_markdown(signed_in_text(user), visible=user is not None)


def build_run_panel(gui: viser.GuiApi, demo: bool, start_speed: str) -> RunPanel:
    """The top of the control panel, in demo mode or not, its Speed box at ``start_speed`` (the
    speed the first run starts at, ``web.pacing.initial_speed``)."""
    gui.configure_theme(dark_mode=False, show_logo=False)
    demo_box = gui.add_checkbox(
        "Demo mode", demo, hint="large type, plain captions, one big Run button; off shows every control"
    )
    gui.add_html(BASE_STYLE)
    style = gui.add_html(DEMO_STYLE, visible=demo)
    with gui.add_folder("Run"):
        caption = gui.add_markdown(DEMO_CAPTION if demo else PLAIN_CAPTION)
        names = [n for n in wording.PRESET_LABELS if n in preset_names()]
        preset = gui.add_dropdown(
            "Scenario",
            tuple(wording.PRESET_LABELS[n] for n in names),
            initial_value=wording.PRESET_LABELS[wording.DEFAULT_PRESET],
        )
        run_btn = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
        pause_btn = gui.add_button("Pause", disabled=True, icon=viser.Icon.PLAYER_PAUSE)
        stop_btn = gui.add_button("Stop", disabled=True, color="red", icon=viser.Icon.PLAYER_STOP)
        reset_btn = gui.add_button("Reset", icon=viser.Icon.REFRESH)
        # what the run is doing, right under its buttons: in view without scrolling at 800 px
        # (below the other controls, demo mode's large type pushed it off the panel); after a
        # divergence, Try the fix directly under it and what the fix is under the button (the
        # sentence above it pushed the button below the fold in demo mode)
        status_md = gui.add_markdown("Ready.")
        fix_btn = gui.add_button(
            "Try the fix",
            visible=False,
            color="orange",
            icon=viser.Icon.TOOL,
            hint="set the smallest gain change that holds both cases",
        )
        fix_md = gui.add_markdown("")
        details_folder = gui.add_folder("Details", expand_by_default=False, visible=False)
        with details_folder:
            details_md = gui.add_markdown("")
        sim_time = gui.add_number("Sim time (s)", 0.0, disabled=True, step=0.01)
        progress = gui.add_progress_bar(0.0)
        speed = gui.add_dropdown(
            "Speed",
            tuple(controls.SPEEDS),
            initial_value=start_speed,
            hint="simulated seconds per second",
        )
        speed_readout = SpeedReadout(gui)  # the speed the run plays at, measured (web.plots)
        compare = gui.add_checkbox(
            COMPARE_PLAIN if demo else COMPARE_LABEL,
            False,
            hint="run the comparison law beside the paper's law, on the same disturbance",
        )
        follow = gui.add_checkbox("Follow camera", True, hint="off: a free camera")
        share_btn = gui.add_button(
            "Share",
            icon=viser.Icon.SHARE,
            hint="a link that opens this dashboard on this run at this moment, or on this what-if",
        )
        share_md = gui.add_markdown("")
        events_md = gui.add_markdown("")
    return RunPanel(
        demo=demo_box,
        style=style,
        caption=caption,
        preset=preset,
        label_to_preset={wording.PRESET_LABELS[n]: n for n in names},
        run_btn=run_btn,
        pause_btn=pause_btn,
        stop_btn=stop_btn,
        reset_btn=reset_btn,
        speed=speed,
        speed_readout=speed_readout,
        compare=compare,
        follow=follow,
        sim_time=sim_time,
        progress=progress,
        status_md=status_md,
        events_md=events_md,
        fix_btn=fix_btn,
        fix_md=fix_md,
        details_folder=details_folder,
        details_md=details_md,
        share_btn=share_btn,
        share_md=share_md,
    )


@dataclass
class FunnelInputs:
    """The inputs of one axis's funnel: (upper, lower) bound at t = 0 and final, decay rate."""

    start: viser.GuiVector2Handle
    end: viser.GuiVector2Handle
    mu: viser.GuiNumberHandle[float]


@dataclass
class ScenarioInputs:
    """The "Scenario details" folder: duration, disturbance, the start, the three funnels.

    No input has a min or max of its own (viser's would clamp an entry silently): the
    Scenario model checks every entry, and ``note`` says what it refused."""

    folder: viser.GuiFolderHandle
    note: viser.GuiMarkdownHandle
    duration: viser.GuiNumberHandle[float]
    disturbance: viser.GuiDropdownHandle[str]
    start: viser.GuiVector3Handle
    funnel: dict[str, FunnelInputs]

    def entries(self) -> list[viser.GuiInputHandle[Any]]:
        """The inputs an entry can be refused in (every one but the disturbance)."""
        entries: list[viser.GuiInputHandle[Any]] = [self.duration, self.start]
        return entries + [h for f in self.funnel.values() for h in (f.start, f.end, f.mu)]


def build_scenario_inputs(gui: viser.GuiApi) -> ScenarioInputs:
    folder = gui.add_folder("Scenario details", expand_by_default=False)
    with folder:
        note = gui.add_markdown("")
        duration = gui.add_number("Duration (s)", 60.0, step=1.0)
        disturbance = gui.add_dropdown("Disturbance", tuple(controls.DISTURBANCES))
        initial = gui.add_vector3(
            "Start x, y (m), psi (rad)",
            (-2.0, 2.0, 0.0),
            step=0.01,
            hint="the vehicle's position and heading at t = 0",
        )
        funnel = {}
        for axis in controls.FUNNEL_AXES:
            unit = "rad" if axis == "psi" else "m"
            start = gui.add_vector2(
                f"e_{axis} at t=0 ({unit})",
                (1.0, 1.0),
                step=0.01,
                hint=f"(upper, lower) bound of e_{axis} at t = 0",
            )
            end = gui.add_vector2(
                f"e_{axis} final ({unit})",
                (0.1, 0.1),
                step=0.001,
                hint=f"(upper, lower) bound of e_{axis} as t grows",
            )
            mu = gui.add_number(f"e_{axis} decay (1/s)", 0.1, step=0.01)
            funnel[axis] = FunnelInputs(start, end, mu)
    return ScenarioInputs(folder, note, duration, disturbance, initial, funnel)


@dataclass
class GainInputs:
    """The "Gains" folder: per ``controls.SLIDERS`` entry a slider and a number box holding
    the gain itself as typed (``boxes``, in the same order), and Reset to paper."""

    folder: viser.GuiFolderHandle
    note: viser.GuiMarkdownHandle
    sliders: list[tuple[GainSlider, viser.GuiSliderHandle[float]]]
    boxes: list[viser.GuiTextHandle]
    reset_btn: viser.GuiButtonHandle


def build_gains(gui: viser.GuiApi) -> GainInputs:
    folder = gui.add_folder("Gains", expand_by_default=False)
    with folder:
        gui.add_markdown(
            "Marks: the paper's value (Section 4.1). Sliders with a value in their name move "
            "on a log scale. The box under each slider is the gain itself: type a value there."
        )
        note = gui.add_markdown("")
        sliders, boxes = [], []
        for spec in controls.SLIDERS:
            lo, hi = spec.bounds
            h = gui.add_slider(
                spec.caption(spec.paper),
                min=lo,
                max=hi,
                step=spec.step,
                initial_value=spec.position(spec.paper),
                marks=spec.marks(),
            )
            sliders.append((spec, h))
            # a text box: a number box of the browser drops the "e" of 1e12 as it is typed
            # (it became 112 without a word), and a gain is often written so
            boxes.append(
                gui.add_text(
                    f"{spec.label} =",
                    controls.box_text(spec.paper),
                    hint=f"the gain {spec.label} itself (no log): 1200 or 1.2e3",
                )
            )
        reset_btn = gui.add_button("Reset to paper")
    return GainInputs(folder, note, sliders, boxes, reset_btn)


@dataclass
class PlotTabs:
    """The plot panel, docked right: Funnels, Signals, Results and History tabs."""

    panel: viser.PanelHandle
    plots: PlotPanel
    plots_caption: viser.GuiMarkdownHandle
    results_caption: viser.GuiMarkdownHandle
    metrics_md: viser.GuiMarkdownHandle
    links_md: viser.GuiMarkdownHandle
    history_tab: viser.GuiTabHandle
    history_filter: viser.GuiTextHandle
    history: viser.GuiDropdownHandle[str]
    refresh_btn: viser.GuiButtonHandle
    run_id_in: viser.GuiTextHandle
    open_btn: viser.GuiButtonHandle
    delete_btn: viser.GuiButtonHandle
    timeline: viser.GuiSliderHandle[float]
    play_btn: viser.GuiButtonHandle
    history_md: viser.GuiMarkdownHandle
    #: a link-button to the run's one-page summary (report.html), shown once a run has ended
    summary: viser.GuiHtmlHandle


def build_plot_tabs(gui: viser.GuiApi, demo: bool) -> PlotTabs:
    panel = gui.add_panel()
    funnels = panel.add_tab("Funnels", viser.Icon.CHART_LINE)
    signals = panel.add_tab("Signals", viser.Icon.WAVE_SINE)
    with funnels:
        plots_caption = gui.add_markdown(PLOTS_CAPTION, visible=demo)
    plots = PlotPanel(gui, funnels, signals)
    with panel.add_tab("Results", viser.Icon.TABLE):
        results_caption = gui.add_markdown(RESULTS_CAPTION, visible=demo)
        metrics_md = gui.add_markdown(wording.metrics_table({}))
        links_md = gui.add_markdown("")
    history_tab = panel.add_tab("History", viser.Icon.HISTORY)
    with history_tab:
        history_filter = gui.add_text(
            "Filter",
            "",
            hint="words each listed run must hold: scenario, law, status, end cause, id ('case 1 diverged')",
        )
        history = gui.add_dropdown("Past run", ("(press Refresh)",))
        refresh_btn = gui.add_button("Refresh", icon=viser.Icon.REFRESH)
        run_id_in = gui.add_text("Run id", "", hint="a run's id, from this list or the API")
        open_btn = gui.add_button(
            "Open", icon=viser.Icon.PLAYER_TRACK_NEXT, hint="watch it live, or replay it if it has ended"
        )
        delete_btn = gui.add_button(
            "Delete",
            icon=viser.Icon.TRASH,
            color="red",
            hint="delete the ended run in the Run id box, with its recorded series (a run this tab started)",
        )
        timeline = gui.add_slider(
            "Timeline (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, visible=False
        )
        play_btn = gui.add_button(
            "Play replay",
            icon=viser.Icon.PLAYER_PLAY,
            visible=False,
            hint="play the replay from the timeline, at the Speed above",
        )
        history_md = gui.add_markdown("")
        summary = gui.add_html("", visible=False)
    plots.add_overlay_controls(history_tab)
    return PlotTabs(
        panel=panel,
        plots=plots,
        plots_caption=plots_caption,
        results_caption=results_caption,
        metrics_md=metrics_md,
        links_md=links_md,
        history_tab=history_tab,
        history_filter=history_filter,
        history=history,
        refresh_btn=refresh_btn,
        run_id_in=run_id_in,
        open_btn=open_btn,
        delete_btn=delete_btn,
        timeline=timeline,
        play_btn=play_btn,
        history_md=history_md,
        summary=summary,
    )
