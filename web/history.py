"""The History tab's runs: the newest stored runs offered in its dropdown (the one picked
goes into the Run id box), filtered by words, deleted or renamed (a label of the person's
own), and the run Open looks up, with its compare partner.
"""

from __future__ import annotations

from server.exceptions import Conflict, Forbidden, InvalidInput, NotFound
from server.model import RunView
from web.bridge import Bridge
from web.panels import PlotTabs
from web.plain import scenario_words
from web.runs import Runs
from web.wording import PLAIN_LAW_NAMES, run_label
from web.writes import set_value

HISTORY_ROWS = 30  # runs offered in the history dropdown
FILTER_SCAN = 500  # the newest runs a filter looks through


def haystack(run: RunView, label: str) -> str:
    """What a filter's words are looked for in: the run's line ``label`` (with the run's own
    label, if it has one), its end cause and law code."""
    return f"{label} {run.end_cause or ''} {run.law}".lower()


class History:
    """The History tab of one tab (``tabs``), on its ``runs``."""

    def __init__(self, runs: Runs, tabs: PlotTabs):
        self.runs, self.tabs = runs, tabs
        self._listed: dict[str, RunView] = {}  # history dropdown label -> run
        self.plain = False  # demo mode: the lines in its words (web.plain), from the next Refresh

    def wire(self, bridge: Bridge) -> None:
        """Refresh and the dropdown's callbacks (each hands its work to the loop)."""
        self.tabs.refresh_btn.on_click(lambda _: bridge.spawn(self.refresh()))
        self.tabs.history_filter.on_update(lambda _: bridge.spawn(self.refresh()))
        self.tabs.delete_btn.on_click(lambda _: bridge.spawn(self.delete()))
        self.tabs.rename_btn.on_click(lambda _: bridge.spawn(self.rename()))
        self.tabs.history.on_update(bridge.handler(self.chosen))

    async def refresh(self) -> None:
        """Refresh: the newest ``HISTORY_ROWS`` runs into the dropdown, of those that hold
        every word of the Filter box (of the newest ``FILTER_SCAN``)."""
        words = self.tabs.history_filter.value.lower().split()
        page = await self.runs.list_runs(0, FILTER_SCAN if words else HISTORY_ROWS)
        labelled = ((self.line(r), r) for r in page.data)  # each run's line, made once
        matching = [(lb, r) for lb, r in labelled if all(w in haystack(r, lb) for w in words)][:HISTORY_ROWS]
        self._listed = dict(matching)
        empty = "(no run matches the filter)" if words else "(no runs yet)"
        held_id = self.tabs.run_id_in.value.strip()
        self.tabs.history.options = tuple(self._listed) or (empty,)
        # the run in the Run id box stays picked where it is listed (its line may have
        # changed: a new label); the options' change picked the first line otherwise
        line = next((lb for lb, r in matching if r.id == held_id), None)
        if line is not None:
            set_value(self.tabs.history, line)
        held = f"; {len(matching)} of the newest {len(page.data)} match the filter" if words else ""
        self.tabs.history_md.content = (
            f"{page.count} run(s) stored{held}; the newest {len(self._listed)} listed."
        )

    def line(self, run: RunView) -> str:
        """A run's line in the list, in demo mode's words while ``plain``."""
        if self.plain:
            return run_label(run, scenario_words, PLAIN_LAW_NAMES)
        return run_label(run)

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

    async def rename(self) -> None:
        """Rename: the Label box's words become the label of the run in the Run id box, if
        this tab may (it started it, or its user did); the reason in words if not. An empty
        Label clears it. The list is refreshed, so the new label shows (and filters)."""
        run_id = self.tabs.run_id_in.value.strip()
        if not run_id:
            self.tabs.history_md.content = "Pick a run (or type its id) to rename it."
            return
        try:
            run = await self.runs.rename(run_id, self.tabs.label_in.value)
        except NotFound:
            self.tabs.history_md.content = f"No run with id `{run_id}`."
            return
        except Forbidden:
            self.tabs.history_md.content = (
                f"Run `{run_id}` was not started in this tab, so it cannot rename it: "
                "`auv-ppc runs rename ID LABEL` on the server can."
            )
            return
        except InvalidInput as exc:
            self.tabs.history_md.content = f"Not renamed: {exc.errors[0][1]}."
            return
        set_value(self.tabs.label_in, run.label or "")
        await self.refresh()
        said = f"Run `{run_id}` is now “{run.label}”." if run.label else f"Run `{run_id}` has no label now."
        self.tabs.history_md.content = f"{said} " + self.tabs.history_md.content

    def chosen(self) -> None:
        """A run picked in the dropdown: its id into the Run id box, its label (if any) into
        the Label box."""
        run = self._listed.get(self.tabs.history.value)
        if run is not None:
            set_value(self.tabs.run_id_in, run.id)
            set_value(self.tabs.label_in, run.label or "")

    async def pair(self, run_id: str) -> tuple[RunView, list[RunView]]:
        """The run ``run_id`` (NotFound if there is none), and it with its compare partner
        (the other run of its group), the paper's law first."""
        run = await self.runs.get(run_id)
        group = await self.runs.group(run.group) if run.group else [run]
        group.sort(key=lambda r: r.law != "ppc")
        return run, group[:2]
