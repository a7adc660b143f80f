"""Demo mode's look, for people who do not program: large type, plain captions, the advanced
folders and buttons hidden, the demo's scenario, the demo's slow start on the Speed box.

Its intro says "Press Run" until a run has played in the tab, and is shorter after, so that
how a run ends (and Try the fix) fits the panel at 1280x800. Its words are plain (``web.plain``):
the time box, the scenarios offered, the plots' titles and legends, the Results table; each
place keeps expert mode's words in a collapsed Details folder.
"""

from __future__ import annotations

from collections.abc import Sequence

import viser

from web import panels, plain, wording
from web.live import LiveView
from web.pacing import Pacing
from web.panels import PlotTabs, RunPanel
from web.studies_tab import StudiesTab
from web.writes import OwnWrites, set_value


class DemoMode:
    """What demo mode changes in a tab: its run panel ``ui``, plot ``tabs`` (the plots, the
    Studies tab), the ``folders`` hidden in it; ``live``: the runs the tab follows."""

    def __init__(
        self,
        ui: RunPanel,
        tabs: PlotTabs,
        folders: Sequence[viser.GuiFolderHandle],
        studies: StudiesTab,
        pacing: Pacing,
        live: LiveView,
        writes: OwnWrites,
    ):
        self.ui, self.tabs, self.folders = ui, tabs, folders
        self.studies, self.pacing, self.live = studies, pacing, live
        self.writes = writes
        self.played = False  # a run has played in the tab (demo mode's intro is shorter then)
        self.on = False  # demo mode is on (its words are plain: web.plain)

    def set(self, on: bool) -> None:
        """Demo mode on or off."""
        self.on = on
        ui = self.ui
        ui.style.visible = on
        ui.caption.content = panels.demo_caption(self.played) if on else panels.PLAIN_CAPTION
        ui.compare.label = panels.COMPARE_PLAIN if on else panels.COMPARE_LABEL
        self.tabs.plots.set_expert(not on)
        self.studies.set_demo(on)
        for caption in (self.tabs.plots_caption, self.tabs.results_caption):
            caption.visible = on
        for folder in self.tabs.details:  # expert mode's words, in demo mode
            folder.visible = on
        ui.sim_time.label = plain.PLAIN_TIME_LABEL if on else plain.TIME_LABEL
        self._offer_presets(on)
        hidden: tuple[viser.GuiButtonHandle | viser.GuiFolderHandle, ...] = (ui.pause_btn, ui.reset_btn)
        for h in (*hidden, *self.folders):
            h.visible = not on
        default = ui.label_to_preset[ui.preset.value] == wording.DEFAULT_PRESET
        if on and not default and not self.live.tracks:
            set_value(ui.preset, wording.PRESET_LABELS[wording.DEFAULT_PRESET])
        self.pacing.show_initial(on)

    def _offer_presets(self, on: bool) -> None:
        """The Scenario dropdown's labels in the mode's words, the preset chosen kept (the
        tab's own write: the form keeps its edits)."""
        ui = self.ui
        names = [ui.label_to_preset[label] for label in ui.preset.options]
        chosen = ui.label_to_preset[ui.preset.value]
        offered = panels.preset_options(names, on)
        with self.writes.held():
            ui.preset.options = offered
            set_value(ui.preset, offered[names.index(chosen)])

    def run_played(self) -> None:
        """A run plays in the tab: the intro without "Press Run" (room for how it ends)."""
        self.played = True
        if self.ui.demo.value:
            self.ui.caption.content = panels.demo_caption(True)
