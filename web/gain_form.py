"""The Gains folder's form: per gain of ``controls.SLIDERS`` a slider and a text box,
written from a ``Gains`` and read back as the gains they stand for.

A log slider's position is rounded, so the form keeps the value last written to each slider
(``exact``) and reads that value back while the slider stays where it puts it
(``GainSlider.read``): a preset's gains are not changed by showing them. A slider the person
moves writes its box; a gain typed in its box moves the slider (clipped to its travel; the
gain is the typed one) unless the Scenario model refuses it (``web.entries``: the box keeps
the gain). Either change goes to ``on_change`` (the tab's gain coalescer, to its runs).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from sim_core.scenario import Gains
from web import controls
from web.bridge import Bridge
from web.entries import Entries, not_accepted, would_be_refused
from web.panels import GainInputs
from web.writes import OwnWrites


class GainForm:
    """The Gains folder of one tab (``inputs``), its writes told apart by ``writes``."""

    def __init__(
        self,
        inputs: GainInputs,
        writes: OwnWrites,
        entries: Entries,
        on_change: Callable[[dict[str, Any]], None],
    ):
        self.inputs, self.writes, self.entries, self.on_change = inputs, writes, entries, on_change
        self.exact: list[float | None] = [None] * len(controls.SLIDERS)  # gain last written

    def wire(self, bridge: Bridge) -> None:
        """The folder's callbacks (each hands its work to the loop: ``web.bridge``); a typed
        gain is checked once typing settles (``Entries.typed``)."""
        on = bridge.handler
        self.inputs.reset_btn.on_click(on(self.reset))
        for i, (_, slider) in enumerate(self.inputs.sliders):
            slider.on_update(on(partial(self.moved, i)))
        for i, box in enumerate(self.inputs.boxes):
            box.on_update(on(partial(self.entries.typed, f"gain {i}", partial(self.typed, i))))

    def set(self, gains: Gains) -> None:
        """``gains`` into the sliders, their captions and the boxes."""
        with self.writes.held():
            for i, ((spec, h), v) in enumerate(zip(self.inputs.sliders, controls.values_from_gains(gains))):
                self.exact[i] = v
                self.writes.write(h, spec.position(v))
                h.label = spec.caption(v)
                self.writes.write(self.inputs.boxes[i], controls.box_text(v))

    def read(self) -> dict[str, Any]:
        """The ``Gains`` fields the sliders stand for."""
        return controls.gains_from_values(
            [spec.read(h.value, exact) for (spec, h), exact in zip(self.inputs.sliders, self.exact)]
        )

    def reset(self) -> None:
        """Reset to paper: the paper's gains, to the runs too."""
        self.set(Gains())
        self.on_change(self.read())

    def apply(self, changes: dict[str, float]) -> None:
        """``changes`` (e.g. the gains a divergence suggested) over the gains shown."""
        self.set(Gains.model_validate({**self.read(), **changes}))

    def moved(self, i: int) -> None:
        """Slider ``i`` moved by the person: its caption and box follow."""
        if self.writes.active:
            return
        spec, h = self.inputs.sliders[i]
        value = spec.read(h.value, self.exact[i])
        h.label = spec.caption(value)
        self.writes.write(self.inputs.boxes[i], controls.box_text(value))
        self.entries.note("")
        self.on_change({spec.field: self.read()[spec.field]})

    def typed(self, i: int) -> None:
        """A gain typed into box ``i``: the slider follows (clipped to its travel; the gain
        is the typed one), unless the Scenario model refuses it (the box keeps the gain)."""
        if self.writes.active:
            return
        spec, h = self.inputs.sliders[i]
        box, before = self.inputs.boxes[i], self.exact[i]
        before_position = h.value
        text = box.value.strip()  # as typed: the notes below quote it, not its float
        try:
            typed = controls.parse_gain(text)
        except ValueError as exc:
            kept = spec.read(before_position, before)
            self.writes.write(box, controls.box_text(kept))
            self.entries.note(
                not_accepted(
                    f"{spec.label} = {text}",
                    [str(exc)],
                    f"{spec.label} stays {controls.fmt_gain(kept)}",
                ),
                self.inputs.note,
            )
            return
        self.exact[i] = typed
        self.writes.write(h, spec.position(typed))
        found = self.entries.refused()
        if found is not None:
            out_of_range, other = found
            if out_of_range:
                self.exact[i] = before
                self.writes.write(h, before_position)
                kept = spec.read(before_position, before)
                self.writes.write(box, controls.box_text(kept))
                self.entries.note(
                    not_accepted(
                        f"{spec.label} = {text}",
                        out_of_range,
                        f"{spec.label} stays {controls.fmt_gain(kept)}",
                    ),
                    self.inputs.note,
                )
                return
            self.entries.note(would_be_refused(other), self.inputs.note)
        else:
            self.entries.note("", self.inputs.note)
        h.label = spec.caption(typed)
        self.on_change({spec.field: self.read()[spec.field]})
