"""The History tab's runs: the newest stored runs offered in its dropdown (the one picked
goes into the Run id box), and the run Open looks up, with its compare partner.
"""

from __future__ import annotations

from server.model import RunView
from web.bridge import Bridge
from web.panels import PlotTabs
from web.runs import Runs
from web.wording import run_label
from web.writes import set_value

HISTORY_ROWS = 30  # runs offered in the history dropdown


class History:
    """The History tab of one tab (``tabs``), on its ``runs``."""

    def __init__(self, runs: Runs, tabs: PlotTabs):
        self.runs, self.tabs = runs, tabs
        self._listed: dict[str, RunView] = {}  # history dropdown label -> run

    def wire(self, bridge: Bridge) -> None:
        """Refresh and the dropdown's callbacks (each hands its work to the loop)."""
        self.tabs.refresh_btn.on_click(lambda _: bridge.spawn(self.refresh()))
        self.tabs.history.on_update(bridge.handler(self.chosen))

    async def refresh(self) -> None:
        """Refresh: the newest ``HISTORY_ROWS`` runs into the dropdown."""
        page = await self.runs.list_runs(0, HISTORY_ROWS)
        self._listed = {run_label(r): r for r in page.data}
        self.tabs.history.options = tuple(self._listed) or ("(no runs yet)",)
        self.tabs.history_md.content = f"{page.count} run(s) stored; the newest {len(page.data)} listed."

    def chosen(self) -> None:
        """A run picked in the dropdown: its id into the Run id box."""
        run = self._listed.get(self.tabs.history.value)
        if run is not None:
            set_value(self.tabs.run_id_in, run.id)

    async def pair(self, run_id: str) -> tuple[RunView, list[RunView]]:
        """The run ``run_id`` (NotFound if there is none), and it with its compare partner
        (the other run of its group), the paper's law first."""
        run = await self.runs.get(run_id)
        group = await self.runs.group(run.group) if run.group else [run]
        group.sort(key=lambda r: r.law != "ppc")
        return run, group[:2]
