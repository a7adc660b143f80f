"""The History tab's runs: the newest stored runs offered in its dropdown (the one picked
goes into the Run id box), and the run Open looks up, with its compare partner.
"""

from __future__ import annotations

from server.exceptions import Conflict, Forbidden, NotFound
from server.model import RunView
from web.bridge import Bridge
from web.panels import PlotTabs
from web.runs import Runs
from web.wording import run_label
from web.writes import set_value

HISTORY_ROWS = 30  # runs offered in the history dropdown
FILTER_SCAN = 500  # the newest runs a filter looks through


def haystack(run: RunView, label: str) -> str:
    """What a filter's words are looked for in: the run's line ``label``, its end cause and
    law code."""
    return f"{label} {run.end_cause or ''} {run.law}".lower()


class History:
    """The History tab of one tab (``tabs``), on its ``runs``."""

    def __init__(self, runs: Runs, tabs: PlotTabs):
        self.runs, self.tabs = runs, tabs
        self._listed: dict[str, RunView] = {}  # history dropdown label -> run

    def wire(self, bridge: Bridge) -> None:
        """Refresh and the dropdown's callbacks (each hands its work to the loop)."""
        self.tabs.refresh_btn.on_click(lambda _: bridge.spawn(self.refresh()))
        self.tabs.history_filter.on_update(lambda _: bridge.spawn(self.refresh()))
        self.tabs.delete_btn.on_click(lambda _: bridge.spawn(self.delete()))
        self.tabs.history.on_update(bridge.handler(self.chosen))

    async def refresh(self) -> None:
        """Refresh: the newest ``HISTORY_ROWS`` runs into the dropdown, of those that hold
        every word of the Filter box (of the newest ``FILTER_SCAN``)."""
        words = self.tabs.history_filter.value.lower().split()
        page = await self.runs.list_runs(0, FILTER_SCAN if words else HISTORY_ROWS)
        labelled = ((run_label(r), r) for r in page.data)  # each run's line, made once
        matching = [(lb, r) for lb, r in labelled if all(w in haystack(r, lb) for w in words)][:HISTORY_ROWS]
        self._listed = dict(matching)
        empty = "(no run matches the filter)" if words else "(no runs yet)"
        self.tabs.history.options = tuple(self._listed) or (empty,)
        held = f"; {len(matching)} of the newest {len(page.data)} match the filter" if words else ""
        self.tabs.history_md.content = (
            f"{page.count} run(s) stored{held}; the newest {len(self._listed)} listed."
        )

    async def delete(self) -> None:
        """Delete: the ended run in the Run id box, if this tab may (it started it, or its
        user did); the reason in words if not. The list is refreshed."""
        run_id = self.tabs.run_id_in.value.strip()
        if not run_id:
            self.tabs.history_md.content = "Pick a run (or type its id) to delete it."
            return
        try:
            await self.runs.delete(run_id)
        except NotFound:
            self.tabs.history_md.content = f"No run with id `{run_id}`."
            return
        except Forbidden:
            self.tabs.history_md.content = (
                f"Run `{run_id}` was not started in this tab, so it cannot delete it: its control "
                "token or the admin's can (DELETE /api/runs/ID), or `auv-ppc runs delete ID` on the server."
            )
            return
        except Conflict:
            self.tabs.history_md.content = f"Run `{run_id}` is still live: stop it first."
            return
        set_value(self.tabs.run_id_in, "")
        await self.refresh()
        self.tabs.history_md.content = f"Deleted run `{run_id}`. " + self.tabs.history_md.content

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
