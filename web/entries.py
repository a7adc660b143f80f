"""Entry validation: what a person types into a box of the control panel is checked against
the Scenario model once typing pauses, and an entry the model refuses changes nothing.

A box sends every keystroke ("5000" arrives as 5, 50, 500, 5000, and an entry refused goes
back to its value before them), so the entries are checked ``ENTRY_SETTLE_S`` after the last
one (``Entries``). A Scenario details entry out of its field's range goes back to its last
value and the note beside the inputs says why, with the range allowed (``web.refusal``); one
the model refuses for another reason (a start outside its funnel) stays, and the note says
that a run would be refused. The gain boxes are checked the same way (``web.gain_form``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import viser
from pydantic import ValidationError

from sim_core.scenario import Scenario
from web.bridge import Bridge
from web.coalescer import Coalescer
from web.panels import ScenarioInputs
from web.refusal import refusal
from web.writes import OwnWrites

#: a typed entry is checked once typing pauses this long
ENTRY_SETTLE_S = 0.4


def fmt_entry(value: object) -> str:
    """An input's value for a sentence: 60, (1, 0.1), (-2, 2, 0)."""
    if isinstance(value, tuple):
        return "(" + ", ".join(f"{float(v):g}" for v in value) + ")"
    return f"{float(value):g}" if isinstance(value, int | float) else str(value)


def not_accepted(entry: str, reasons: list[str], stays: str) -> str:
    """An entry refused and put back: ``**Duration (s): -3 not accepted:** <why>. It stays 60.``"""
    return f"**{entry} not accepted:** " + "; ".join(reasons) + f". {stays}."


def would_be_refused(reasons: list[str]) -> str:
    """An entry kept that a run's start would refuse."""
    return "**A run would be refused:** " + "; ".join(reasons)


class Entries:
    """The control panel's typed entries: checked once typing settles, against the scenario
    they make (``scenario``: the inputs read as a Scenario, raising pydantic's
    ValidationError); what the model said goes to the notes beside the inputs and ``say``
    (the status line)."""

    def __init__(
        self,
        bridge: Bridge,
        writes: OwnWrites,
        inputs: ScenarioInputs,
        gains_note: viser.GuiMarkdownHandle,
        scenario: Callable[[], Scenario],
        say: Callable[[str], None],
    ):
        self.writes, self.inputs, self.gains_note = writes, inputs, gains_note
        self.scenario, self.say = scenario, say
        self._settle = Coalescer(bridge, ENTRY_SETTLE_S, self._settled)
        self._kept: dict[str, Any] = {}  # input label -> its last value not refused

    def typed(self, key: str, check: Callable[[], None]) -> None:
        """An entry was typed (its box's callback): ``check()`` runs once typing settles
        (entries of the same ``key`` in a burst are checked once)."""
        if not self.writes.active:
            self._settle.add({key: check})

    def wire(self, bridge: Bridge) -> None:
        """The Scenario details entries' callbacks (each hands its work to the loop)."""
        for h in self.inputs.entries():
            h.on_update(bridge.handler(partial(self.entry_typed, h)))

    def entry_typed(self, h: viser.GuiInputHandle[Any]) -> None:
        """A Scenario details entry was typed: :meth:`changed` once typing settles."""
        self.typed(h.label, partial(self.changed, h))

    def flush(self) -> None:
        """Check the entries typed so far now (the settle timer does this)."""
        self._settle.flush()

    def _settled(self, checks: dict[str, Callable[[], None]]) -> None:
        for check in checks.values():
            check()

    def keep_all(self) -> None:
        """The inputs as they stand are the values an entry refused goes back to."""
        self._kept = {h.label: h.value for h in self.inputs.entries()}

    def refused(self) -> tuple[list[str], list[str]] | None:
        """What the model refuses of the inputs as they stand (``web.refusal.refusal``: the
        entries out of their field's range, every other refusal), or None."""
        try:
            self.scenario()
        except ValidationError as exc:
            return refusal(exc)
        return None

    def note(self, text: str, where: viser.GuiMarkdownHandle | None = None) -> None:
        """What the model said of the last entry, beside the inputs (``where``: that
        folder's note; None: both) and, if anything, in the status line too."""
        for note in (where,) if where is not None else (self.inputs.note, self.gains_note):
            note.content = text
        if text:
            self.say(text)

    def changed(self, h: viser.GuiInputHandle[Any]) -> None:
        """A Scenario details entry: one out of its field's range is refused (the input
        goes back to its last value, and the note says why, with the range allowed); one
        the model refuses for another reason (e.g. a start outside its funnel) stays, and
        the note says that a run would be refused."""
        if self.writes.active:
            return
        found = self.refused()
        if found is not None:
            out_of_range, other = found
            if out_of_range and h.label in self._kept:
                typed, kept = h.value, self._kept[h.label]
                self.writes.write(h, kept)
                entry, stays = f"{h.label}: {fmt_entry(typed)}", f"It stays {fmt_entry(kept)}"
                self.note(not_accepted(entry, out_of_range, stays), self.inputs.note)
                return
            self._kept[h.label] = h.value
            self.note(would_be_refused(out_of_range + other), self.inputs.note)
            return
        self._kept[h.label] = h.value
        self.note("", self.inputs.note)
