"""Demo mode speaks plain words (issue 22 item 9): a tab in demo mode, driven without a
browser (tests/web/test_session.py's harness), shows none of expert mode's technical terms,
and keeps each of them under a Details folder.

"What the tab shows" is read from its GUI elements as viser holds them: the label, text,
options, title, legend and axis labels of every element whose folders and tabs are all
visible, apart from those inside a folder titled Details (what is "under details")."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import viser

from server.service import RunService
from web import plain, status
from web.session import Session
from web.writes import set_value

from .test_session import _until, _with_tab

#: expert mode's terms (issue 22 item 9), none of which demo mode may show
FORBIDDEN = (
    "Sim time",
    "funnels have closed in",
    "in its funnel",
    "e_x",
    "e_psi",
    "K2 = 1200",
    "delta = 0.02",
    "printed gains",
    "printed",
    "beside the comparison law",
    "paper (32)",
    "comparison (51)",
    "(32)",
    "(51)",
    "settling time",
    "integral of",
    "min funnel margin",
    "share of its width",
    "Theta_hat",
    "m11_hat",
    "N(chi2)",
    "Nussbaum",
    "Draws per point",
)


def _handles(obj: Any) -> Iterator[Any]:
    """The viser handles an object of the tab holds (in its fields, lists, tuples, dicts)."""
    for value in vars(obj).values():
        items = value.values() if isinstance(value, dict) else value
        for item in items if isinstance(items, list | tuple | type({}.values())) else [items]:
            for x in item if isinstance(item, tuple) else (item,):
                if hasattr(x, "_impl") and hasattr(x._impl, "props"):
                    yield x


def _texts_of(handle: Any) -> list[str]:
    props = handle._impl.props
    out = [str(getattr(props, k)) for k in ("label", "title") if getattr(props, k, None)]
    if isinstance(handle, viser.GuiMarkdownHandle):
        out.append(handle.content)
    if getattr(props, "options", None):
        out += [str(o) for o in props.options]
    for group in ("series", "axes"):
        out += [str(s.get("label", "")) for s in getattr(props, group, None) or ()]
    return out


def _place(session: Session, handle: Any) -> tuple[bool, bool]:
    """(shown: it and every container it is in are visible, under details: one of those
    containers is a Details folder)."""
    containers = session.client.gui._container_handle_from_uuid
    shown, details = bool(getattr(handle._impl.props, "visible", True)), False
    parent = containers.get(handle._impl.parent_container_id)
    while parent is not None and hasattr(parent, "_impl"):
        props = parent._impl.props
        shown = shown and bool(getattr(props, "visible", True))
        details = details or getattr(props, "label", None) == plain.DETAILS
        parent = containers.get(parent._impl.parent_container_id)
    return shown, details


def shown_texts(session: Session) -> tuple[list[str], list[str]]:
    """(what the tab shows, what it keeps under its Details folders)."""
    owners = (session.ui, session.ui.speed_readout, session.tabs, session.plots, session.studies_tab)
    owners += (session.scenario_in, session.gains)
    plots = [p.handle for p in session.plots.panels.values()]
    handles = {id(h): h for h in [*(h for o in owners for h in _handles(o)), *plots]}
    seen, details = [], []
    for h in handles.values():
        shown, under = _place(session, h)
        if shown:
            (details if under else seen).extend(_texts_of(h))
    return seen, details


def jargon(texts: list[str]) -> list[tuple[str, str]]:
    return [(word, text) for text in texts for word in FORBIDDEN if word in text]


def test_demo_mode_shows_no_expert_term_before_during_and_after_a_lost_run_and_keeps_them_under_details(
    tmp_path,
):
    """Case 1 beside the standard controller, in demo mode: lost to the sway mismatch (the
    fix offered), the pair's results, the fix set and run. Every status said, every element
    shown, the History list: plain. Details: the terms."""

    async def body(service: RunService, session: Session) -> None:
        ui = session.ui
        shown, details = shown_texts(session)
        assert not jargon(shown), jargon(shown)
        assert "Time (s)" in shown and "Sim time (s)" in "\n".join(details)
        said: list[str] = []
        say = session.say
        session.say = lambda text: (said.append(text), say(text))[1]  # type: ignore[method-assign]
        set_value(ui.preset, plain.PLAIN_PRESET_LABELS["paper-case-1"])  # as a person picks it
        assert session.form.preset_name() == "paper-case-1"
        set_value(session.scenario_in.duration, 40.0)  # the standard controller runs on to 40 s
        session._set_speed_value("as fast as possible")
        set_value(ui.compare, True)
        await session._run()
        await _until(lambda: session.live.all_final and ui.fix_btn.visible, 150, "the pair to end")
        at_end, details_at_end = shown_texts(session)
        assert "| time to settle in x (s) |" in ui.status_md.content or any(
            "| time to settle in x (s) |" in t for t in at_end
        )
        session._apply_fix()
        await session._run()
        await _until(lambda: "with changed settings" in ui.status_md.content, 30, "the fixed run")
        await session.stop_runs()
        await _until(lambda: session.live.all_final, 30, "the fixed run to stop")
        await session.history.refresh()
        shown, details = shown_texts(session)
        assert not jargon(said), jargon(said)
        assert not jargon(at_end), jargon(at_end)
        assert not jargon(shown), jargon(shown)
        assert any("The new controller lost the vehicle" in s for s in said), said
        assert any(s.startswith("The fix is set") for s in said), said
        # each term is under a Details folder
        kept = "\n".join(details + details_at_end)
        for term in (
            "Sim time",
            "in its funnel",
            "e_psi (rad)",
            "K2 = 1200, delta = 0.02",
            "paper (32)",
            "comparison (51)",
            "settling time of e_x",
            "integral of ‖e‖",
            "min funnel margin (share of its width)",
            "Theta_hat, m11_hat",
            "N(chi2) and chi2 (Nussbaum gain)",
            "Paper, Case 1, modified: duration = 40, K2 = 1200, delta = 0.02",
            "The paper's law lost the vehicle",
        ):
            assert term in kept, term
        # expert mode: its own words again, and no Details folder in the run panel
        session.set_demo(False)
        shown, _ = shown_texts(session)
        everything = "\n".join(shown)
        for term in ("Sim time (s)", "e_x (m) in its funnel", "settling time of e_x (s)", "Nussbaum gain"):
            assert term in everything, (term, session.tabs.metrics_md.content)
        assert "Paper, Case 1 (printed gains)" in ui.preset.options
        assert not ui.details_folder.visible

    _with_tab(tmp_path, body, demo=True)


def test_the_demo_speed_up_says_the_bounds_have_closed_in():
    said = status.paced_up("Demo", "10x", plain=True)
    assert said == "Running **Demo**: the bounds have closed in, now at 10x."
    assert "funnels have closed in" in status.paced_up("Demo", "10x")
    assert status.running("Demo", pair=True, plain=True) == "Running **Demo** beside the standard controller."
