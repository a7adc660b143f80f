"""The tab's links: the Share button's, and the page's link it opened on (issue 24).

``Sharing`` is one tab's: Share gives the links to what the tab shows (its run at the
moment shown, :func:`web.links.run_link`; the what-if in its inputs,
:func:`web.links.what_if_link`) in a window over the page and under the button; and
``open_link`` opens the link a tab was opened on (a stored run held at a moment, or a
what-if filled into the form, ready to Run). A link it cannot open is said, naming the
field, and changes nothing. On the event loop only.
"""

from __future__ import annotations

from typing import Protocol

import viser
from pydantic import ValidationError

from server.exceptions import NotFound
from sim_core.errors import describe
from web import links, share_words
from web.bridge import Bridge
from web.live import LiveView
from web.panels import PlotTabs, RunPanel
from web.replay import Replay
from web.runs import Runs
from web.scenario_form import ScenarioForm
from web.writes import OwnWrites, set_value


class Window(Protocol):
    """A modal window of the tab (viser 1.1 does not export its handle's class)."""

    closed: bool

    def close(self) -> None: ...


class Tab(Protocol):
    """What sharing needs of its tab (``web.session.Session``)."""

    runs: Runs
    ui: RunPanel
    tabs: PlotTabs
    form: ScenarioForm
    live: LiveView
    replay: Replay | None
    writes: OwnWrites
    bridge: Bridge
    client: viser.ClientHandle
    origin: str  # the page's scheme://host:port, for the links
    token_required: bool  # the server needs its token (the links say so; they never hold it)

    def say(self, text: str) -> None: ...

    def set_demo(self, on: bool) -> None: ...

    def load_preset(self) -> None: ...

    async def open_run(self, run_id: str, at: float | None = None) -> None: ...


class Sharing:
    """A tab's Share button and its opening link (the module's flow)."""

    def __init__(self, tab: Tab):
        self.tab = tab
        self.modal: Window | None = None  # the Share button's window, while open

    def shown_run(self) -> tuple[str, float] | None:
        """The run the tab shows and its moment: the replay's at its timeline, else the
        tab's first run at its simulated time."""
        tab = self.tab
        if tab.replay is not None:
            return tab.replay.tracks[0].run_id, float(tab.tabs.timeline.value)
        first = tab.live.first
        return (first.run_id, float(first.t)) if first is not None else None

    def share(self) -> None:
        """Share: the links to the run at its moment and to the what-if in the inputs."""
        tab = self.tab
        at = self.shown_run()
        run_link = links.run_link(tab.origin, at[0], at[1]) if at is not None else None
        what_if = refused = None
        try:
            what_if = links.what_if_link(tab.origin, tab.form.read(), bool(tab.ui.compare.value))
        except ValidationError as exc:
            refused = "; ".join(describe(exc))
        text = share_words.share_text(run_link, at, what_if, refused, tab.token_required)
        # in a window over the page, where the person looks after pressing Share (the panel
        # may hold the button at its foot, the text below it out of view); and under the
        # button, to copy again after the window is closed
        tab.ui.share_md.content = text
        self.close()
        gui = tab.client.gui
        with gui.add_modal(share_words.SHARE_TITLE) as modal:
            gui.add_markdown(text)
            close = gui.add_button("Close", hint="the links stay under the Share button")
        close.on_click(tab.bridge.handler(self.close))
        self.modal = modal

    def close(self) -> None:
        if self.modal is not None and not self.modal.closed:
            self.modal.close()
        self.modal = None

    async def open_link(self, query: str) -> None:
        """Open what the page's link asks (:mod:`web.links`): a run from a time, or a what-if
        in the form; one it cannot open is said, naming the field, and changes nothing."""
        tab = self.tab
        try:
            link = links.parse(query)
        except links.LinkRefused as exc:
            tab.say(share_words.link_refused(exc.field, exc.why))
            return
        if isinstance(link, links.WhatIf):
            if link.preset not in tab.form.label_to_preset.values():
                offered = ", ".join(tab.form.label_to_preset.values())
                tab.say(share_words.link_refused("preset", f"the dashboard offers {offered}"))
                return
            # a link sent to someone is their first visit, in demo mode, which hides the
            # folders the link fills in: the tab leaves it to show them
            left_demo = bool(tab.ui.demo.value)
            if left_demo:
                set_value(tab.ui.demo, False)
                tab.set_demo(False)
            tab.form.from_link(link.preset, link.fields)
            tab.load_preset()
            with tab.writes.held():
                set_value(tab.ui.compare, link.compare)
            tab.say(share_words.what_if_opened(link.scenario(), link.compare, left_demo))
            return
        if link is None:
            return
        try:
            run = await tab.runs.get(link.run_id)
        except NotFound:
            tab.say(share_words.link_refused("run", f"no run with id {link.run_id!r} on this server"))
            return
        if link.t is not None and not run.live and link.t > run.progress.t + 1e-9:
            why = f"the run ends at {run.progress.t:.2f} s (got {link.t:g})"
            tab.say(share_words.link_refused("t", why))
            return
        # shown at t, held there: the moment the link names stays on screen until the
        # person plays on from it (Play replay)
        await tab.open_run(link.run_id, at=link.t)
        if tab.replay is None:  # live: watched as it runs, from now
            return
        tab.say(share_words.run_opened(link.run_id, float(tab.tabs.timeline.value), tab.replay.t_end))
