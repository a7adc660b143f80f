"""The Studies tab's elements and what its inputs describe (no service, no study's state).

``StudiesPanel`` builds the tab as viser's examples build a panel: a note for demo mode, a
Study folder (preset, duration, one or two axes, draws, seed, Run and Cancel, progress, the
outcome map or scatter, its cells to pick, Replay) and a Tune folder (gain, range, objective, trials, Tune and
Cancel, progress, the best-so-far curve, Run with these gains). Its inputs react to each
other only (an axis or gain chosen puts its default range in; the sample count follows the
inputs) and are read as the Study or TuneSpec they describe (``web.study_inputs``).
``web.studies_tab.StudiesTab`` is this panel with its study and tune: it wires the buttons to
the study service. The handles are the tab's attributes, as its tests drive them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import viser
from viser import uplot

from sim_core.presets import preset_names
from studies.spec import Study
from studies.tune import TuneSpec
from web import study_inputs, study_maps
from web.study_inputs import AXES, GRID, NO_AXIS, OBJECTIVES, TUNE_GAINS, UNIFORM
from web.study_maps import COLOUR_BY
from web.writes import set_value

#: the cell list's first line: no cell picked (the list has no cells before a study's samples)
NO_CELL = "(pick a cell of the map)"


class StudiesPanel:
    """The Studies tab's elements, in ``container`` (a tab of the plot panel)."""

    def __init__(self, gui: viser.GuiApi, container: Any):
        self.gui = gui
        with container:
            self.demo_note = gui.add_markdown(
                "Studies run many simulations at once: turn **Demo mode** off to use them."
            )
            self.folder = gui.add_folder("Study", expand_by_default=True)
            with self.folder:
                self._build_study()
            self.tune_folder = gui.add_folder("Tune gains", expand_by_default=False)
            with self.tune_folder:
                self._build_tune()

    def _build_study(self) -> None:
        gui = self.gui
        names = preset_names()
        self.preset = gui.add_dropdown(
            "Preset", tuple(names), initial_value="demo-sinusoid" if "demo-sinusoid" in names else names[0]
        )
        self.duration = gui.add_number("Run length (s)", 20.0, min=1.0, max=3600.0, step=1.0)
        self.axis_in = []
        for k, default in enumerate(("disturbance.speed", "vehicle.mass_scale.0")):
            options = tuple(AXES) if k == 0 else (NO_AXIS, *AXES)
            path = gui.add_dropdown(f"Axis {k + 1}", options, initial_value=default)
            kind = gui.add_dropdown(f"Axis {k + 1} kind", (GRID, UNIFORM), initial_value=GRID)
            rng = gui.add_vector2(f"Axis {k + 1} lo, hi", AXES[default], step=0.01)
            points = gui.add_number(f"Axis {k + 1} points", 3, min=1, max=50, step=1)

            def moved(_: Any, path: Any = path, rng: Any = rng) -> None:
                if path.value in AXES:
                    set_value(rng, AXES[path.value])

            path.on_update(moved)
            self.axis_in.append((path, kind, rng, points))
        self.draws = gui.add_number(
            "Draws per point", 1, min=1, max=1000, step=1, hint="Monte Carlo draws at each grid point"
        )
        self.seed = gui.add_number("Study seed", 0, min=0, max=2**31 - 1, step=1)
        # how many runs Run will start, as the inputs stand (the server's own reading of them)
        self.size_md = gui.add_markdown(self.size_text())
        for handle in (*(h for axis in self.axis_in for h in axis), self.draws):
            handle.on_update(lambda _: setattr(self.size_md, "content", self.size_text()))
        self.run_btn = gui.add_button("Run study", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.cancel_btn = gui.add_button(
            "Cancel study", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
        )
        self.progress: Any = gui.add_progress_bar(0.0)  # viser 1.1 does not export its class
        self.study_md = gui.add_markdown("No study yet.")
        self.colour_by = gui.add_dropdown("Colour / plot by", COLOUR_BY, initial_value="held")
        self.map_img = gui.add_image(np.full((8, 8, 3), 255, dtype=np.uint8), label="Outcome", visible=False)
        self.scatter = self._add_plot(study_maps.scatter_series(), "KPI against the axis", 1.6, visible=False)
        self.map_md = gui.add_markdown("")
        # viser's images report no clicks: a cell of the map is picked from this list instead
        self.cell_pick = gui.add_dropdown(
            "Cell to replay",
            (NO_CELL,),
            hint="a cell of the map: its sample (the worst of the cell's) goes to Replay sample",
        )
        self.replay_k = gui.add_number("Replay sample", 0, min=0, max=100_000, step=1)
        self.replay_btn = gui.add_button(
            "Replay in 3D",
            icon=viser.Icon.PLAYER_TRACK_NEXT,
            disabled=True,
            hint="play that sample as a live run",
        )

    def _build_tune(self) -> None:
        gui = self.gui
        self.tune_gain = gui.add_dropdown("Gain", tuple(TUNE_GAINS), initial_value="controller.gains.K2")
        self.tune_range = gui.add_vector2("Gain low, high", TUNE_GAINS["controller.gains.K2"], step=0.01)
        self.tune_log = gui.add_checkbox("Log scale", True)
        self.tune_objective = gui.add_dropdown("Objective", OBJECTIVES, initial_value="iae_norm")
        self.tune_trials = gui.add_number("Trials", 10, min=1, max=1000, step=1)
        self.tune_btn = gui.add_button("Tune", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.tune_cancel_btn = gui.add_button("Cancel tune", color="red", disabled=True)
        self.tune_progress: Any = gui.add_progress_bar(0.0)  # viser 1.1 does not export its class
        self.tune_md = gui.add_markdown("The tune uses the preset and duration above.")
        self.curve = self._add_plot(study_maps.curve_series(), "Best so far", 1.8)
        self.best_btn = gui.add_button("Run with these gains", icon=viser.Icon.PLAYER_PLAY, disabled=True)

        def gain_moved(_: Any) -> None:
            set_value(self.tune_range, TUNE_GAINS[self.tune_gain.value])

        self.tune_gain.on_update(gain_moved)

    def _add_plot(
        self, series: tuple[uplot.Series, ...], title: str, aspect: float, visible: bool = True
    ) -> viser.GuiUplotHandle:
        """A uPlot panel with nothing drawn yet, its x axis a number (not a time)."""
        return self.gui.add_uplot(
            study_maps.no_points(),
            series,
            title=title,
            aspect=aspect,
            scales={"x": {"time": False}},
            visible=visible,
        )

    def set_demo(self, on: bool) -> None:
        """Studies are for expert mode: in demo mode the tab holds a note only."""
        self.demo_note.visible = on
        self.folder.visible = not on
        self.tune_folder.visible = not on

    # --- what the inputs describe -------------------------------------------------------------

    def _axes(self) -> list[study_inputs.AxisEntry]:
        return [(p.value, k.value, r.value, n.value) for p, k, r, n in self.axis_in]

    def size_text(self) -> str:
        """ "Run starts 2 x 2 = 4 samples" (``study_inputs.size_text``)."""
        return study_inputs.size_text(self._axes(), self.draws.value)

    def spec(self) -> Study:
        """The Study the inputs describe (ValidationError naming the field)."""
        return study_inputs.study_spec(
            self.preset.value, self.duration.value, self._axes(), self.draws.value, self.seed.value
        )

    def tune_body(self) -> TuneSpec:
        """The TuneSpec the inputs describe, on the study's preset, duration and seed."""
        return study_inputs.tune_spec(
            self.preset.value,
            self.duration.value,
            self.tune_gain.value,
            self.tune_range.value,
            self.tune_log.value,
            self.tune_objective.value,
            self.tune_trials.value,
            self.seed.value,
        )
