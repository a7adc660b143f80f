"""The scenario form: the preset chosen, the Scenario details folder and the Gains folder
(``web.gain_form``), written from the preset and read back as the Scenario a run of the tab
would start, their entries checked as they are typed (``web.entries``).

A what-if opened from a link (:mod:`web.links`) is its preset with some fields changed: those
are the form's base while that preset stays chosen (:meth:`ScenarioForm.from_link`), written
into the inputs that show them, and carried as they are for the fields no input shows.

What is read is the preset (with a link's fields) and the tab's edits (duration, disturbance, start, funnels,
gains) applied by ``sim_core.presets.with_overrides``, so the Scenario model checks them
all: a bad value raises pydantic's ValidationError, naming the field and its bounds.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sim_core.presets import load_preset, with_overrides
from sim_core.scenario import Scenario
from web import controls
from web.bridge import Bridge
from web.entries import Entries
from web.gain_form import GainForm
from web.panels import GainInputs, RunPanel, ScenarioInputs
from web.writes import OwnWrites


class ScenarioForm:
    """The preset dropdown of the run panel ``run``, the Scenario details ``inputs`` and the
    Gains folder ``gain_inputs`` of one tab; what the
    model says of an entry goes to ``say`` too (the status line), a gain changed by the
    person to ``on_gain_change`` (the tab's gain coalescer)."""

    def __init__(
        self,
        run: RunPanel,
        inputs: ScenarioInputs,
        gain_inputs: GainInputs,
        writes: OwnWrites,
        bridge: Bridge,
        say: Callable[[str], None],
        on_gain_change: Callable[[dict[str, Any]], None],
    ):
        self.preset, self.label_to_preset = run.preset, run.label_to_preset
        self.inputs, self.writes = inputs, writes
        self.entries = Entries(bridge, writes, inputs, gain_inputs.note, self.read, say)
        self.gains = GainForm(gain_inputs, writes, self.entries, on_gain_change)
        #: a link's what-if: (its preset, its changed fields), the base while that preset is chosen
        self.link: tuple[str, dict[str, Any]] | None = None

    def wire(self, bridge: Bridge) -> None:
        """The entries' and the Gains folder's callbacks (each hands its work to the loop)."""
        self.entries.wire(bridge)
        self.gains.wire(bridge)

    def preset_name(self) -> str:
        return self.label_to_preset[self.preset.value]

    def from_link(self, preset: str, fields: dict[str, Any]) -> None:
        """A link's what-if: ``preset`` chosen, with ``fields`` as its base (checked by
        :func:`web.links.parse`); :meth:`load` then writes them into the inputs."""
        self.link = (preset, dict(fields))
        label = next(label for label, name in self.label_to_preset.items() if name == preset)
        self.writes.write(self.preset, label)

    def base(self) -> Scenario:
        """The chosen preset, with a link's fields while it is that link's preset (another
        preset chosen forgets them)."""
        name = self.preset_name()
        if self.link is not None and self.link[0] != name:
            self.link = None
        sc = load_preset(name)
        return with_overrides(sc, self.link[1]) if self.link is not None else sc

    def load(self) -> Scenario:
        """The chosen preset's scenario (with a link's fields) into the inputs (as the tab's
        own writes; the notes cleared, an entry refused goes back to these values); returned."""
        sc = self.base()
        inputs, write = self.inputs, self.writes.write
        with self.writes.held():
            write(inputs.duration, float(sc.duration))
            write(inputs.disturbance, "as in the scenario")
            x, y, psi = sc.initial.eta
            write(inputs.start, (float(x), float(y), float(psi)))
            for axis, f in inputs.funnel.items():
                fa = getattr(sc.funnel, axis)
                write(f.start, (fa.ebar0, fa.elow0))
                write(f.end, (fa.ebar_inf, fa.elow_inf))
                write(f.mu, fa.mu)
            self.gains.set(sc.controller.gains)
        self.entries.keep_all()
        self.entries.note("")
        return sc

    def read(self) -> Scenario:
        """The preset with the tab's edits: duration, disturbance, funnel, gains.

        Raises pydantic's ValidationError (naming the field and its bounds) for bad values.
        """
        inputs = self.inputs
        over: dict[str, Any] = {
            "duration": float(inputs.duration.value),
            "initial.eta": list(inputs.start.value),
        }
        dist = controls.DISTURBANCES[inputs.disturbance.value]
        if dist is not None:
            over["disturbance"] = dist
        for axis, f in inputs.funnel.items():
            (b0, l0), (b1, l1) = f.start.value, f.end.value
            over.update(
                {
                    f"funnel.{axis}.ebar0": b0,
                    f"funnel.{axis}.elow0": l0,
                    f"funnel.{axis}.ebar_inf": b1,
                    f"funnel.{axis}.elow_inf": l1,
                    f"funnel.{axis}.mu": f.mu.value,
                }
            )
        for field, v in self.gains.read().items():
            over[f"controller.gains.{field}"] = list(v) if isinstance(v, tuple) else v
        return with_overrides(self.base(), over)
