"""What the dashboard's controls offer, as data and pure mappings (no viser imports).

The gain sliders: which gains, their ranges, the paper's value (Section 4.1) marked on each,
and a log scale for the gains whose useful range spans decades (K2 from 1 to 5000, sigma
from 1e-4 to 0.1): a linear slider there would give the paper's value, or the K2 = 1200
that holds both cases, one pixel of travel. A log slider's position is log10 of the gain;
its marks and its label give the gain itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from server.model import Speed
from sim_core.scenario import Gains

PAPER_GAINS = Gains()  # the Section 4.1 values are the model's defaults

#: playback speeds offered, simulated seconds per wall-clock second ("max": unpaced)
SPEEDS: dict[str, Speed] = {
    "0.25x": 0.25,
    "0.5x": 0.5,
    "1x": 1.0,
    "2x": 2.0,
    "5x": 5.0,
    "10x": 10.0,
    "20x": 20.0,
    "50x": 50.0,
    "as fast as possible": "max",
}


@dataclass(frozen=True)
class GainSlider:
    field: str  # Gains field
    comp: int | None  # component of a tuple field; None for a scalar (or all of H, Omega)
    label: str
    lo: float
    hi: float
    log: bool = False
    step: float = 0.001  # in the slider's own units (log10 for a log slider)

    def of(self, gains: Gains) -> float:
        """The gain this slider sets, in ``gains`` (H and Omega: their first component)."""
        v = getattr(gains, self.field)
        return float(v[self.comp or 0] if isinstance(v, tuple) else v)

    @property
    def paper(self) -> float:
        return self.of(PAPER_GAINS)

    def position(self, value: float) -> float:
        """Slider position of a gain value (clipped into the slider's range)."""
        v = min(max(float(value), self.lo), self.hi)
        return round(math.log10(v), 3) if self.log else v

    def value(self, position: float) -> float:
        """Gain value of a slider position, rounded to 4 significant digits on a log slider
        (so the run's event log reads K2 = 1259, not 1258.925411794)."""
        if not self.log:
            return float(position)
        return float(f"{10.0 ** float(position):.4g}")

    def read(self, position: float, exact: float | None) -> float:
        """The gain a slider stands for: ``exact`` (the value last written to it, e.g. a
        preset's K1 psi = 4) while the slider still sits where that value puts it, else
        the value of its position. A log slider's position is rounded, so 4 -> 0.602 ->
        3.999 would otherwise change a preset's gains without anyone touching them."""
        if exact is not None and abs(position - self.position(exact)) < 1e-9:
            return float(exact)
        return self.value(position)

    @property
    def bounds(self) -> tuple[float, float]:
        return self.position(self.lo), self.position(self.hi)

    def marks(self) -> tuple[tuple[float, str], ...]:
        """Ends (decades on a log slider) labelled with gain values, and the paper's value."""
        lo, hi = self.bounds
        paper = self.position(self.paper)
        if self.log:
            ticks = [(float(k), fmt_gain(10.0**k)) for k in range(math.ceil(lo), math.floor(hi) + 1)]
        else:
            ticks = [(lo, fmt_gain(self.lo)), (hi, fmt_gain(self.hi))]
        # the paper's mark replaces a tick too close to it (their labels would overlap)
        near = 0.15 * (hi - lo)
        ticks = [(p, s) for p, s in ticks if abs(p - paper) > near]
        return tuple(sorted(ticks + [(paper, "paper")]))

    def caption(self, value: float) -> str:
        """The slider's label with the gain's value, for a log slider (whose position is
        log10 of the gain)."""
        return f"{self.label} = {fmt_gain(value)}" if self.log else self.label


def fmt_gain(v: float) -> str:
    """A gain for a label: at most 3 significant digits below 1000, whole numbers above
    (0.01, 4, 200, 1200), two digits outside 1e-3 .. 1e4."""
    v = float(v)
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e4:
        return f"{v:.3g}" if abs(v) < 1e3 else f"{v:.0f}"
    return f"{v:.2g}"


def box_text(v: float) -> str:
    """A gain in its box: six significant digits, so that a tuned 116.9234 reads as such
    (1200, 0.05, 1e+06)."""
    return f"{float(v):.6g}"


def parse_gain(text: str) -> float:
    """A gain typed into its box: a plain or scientific number (1200, 1.2e3, 1e12);
    ValueError with the sentence a person reads for anything else."""
    try:
        v = float(text.strip())
    except ValueError:
        raise ValueError(f"{text.strip()!r} is not a number (write 1200 or 1.2e3)") from None
    if not math.isfinite(v):
        raise ValueError(f"{text.strip()!r} is not a finite number")
    return v


SLIDERS: tuple[GainSlider, ...] = (
    GainSlider("K1", 0, "K1 x", 0.001, 10.0, log=True),
    GainSlider("K1", 1, "K1 y", 0.001, 10.0, log=True),
    GainSlider("K1", 2, "K1 psi", 0.01, 20.0, log=True),
    GainSlider("K2", None, "K2", 1.0, 5000.0, log=True),
    GainSlider("K3", 0, "K3 1", 0.01, 100.0, log=True),
    GainSlider("K3", 1, "K3 2", 0.0, 100.0, step=0.1),
    GainSlider("K3", 2, "K3 3", 0.01, 100.0, log=True),
    GainSlider("K3", 3, "K3 4", 0.0, 100.0, step=0.1),
    GainSlider("K3", 4, "K3 5", 0.01, 100.0, log=True),
    GainSlider("gamma", None, "gamma", 0.1, 200.0, log=True),
    GainSlider("gamma_chi", None, "gamma_chi", 0.01, 10.0, log=True),
    GainSlider("Gamma", None, "Gamma", 0.01, 500.0, log=True),
    GainSlider("sigma", None, "sigma", 1e-4, 0.1, log=True),
    GainSlider("H", None, "H (all j)", 0.1, 500.0, log=True),
    GainSlider("Omega", None, "Omega (all j)", 1e-4, 0.1, log=True),
    GainSlider("delta", None, "delta (m^2)", 0.005, 5.0, log=True),
)

#: fields whose three components one slider sets together
ALL_COMPONENTS = ("H", "Omega")


def gains_from_values(values: list[float]) -> dict[str, Any]:
    """The ``Gains`` fields set by the sliders, from their gain values (in SLIDERS order)."""
    out: dict[str, Any] = {}
    for s, v in zip(SLIDERS, values, strict=True):
        if s.comp is None:
            out[s.field] = (v,) * 3 if s.field in ALL_COMPONENTS else v
        else:
            out.setdefault(s.field, {})[s.comp] = v
    return {k: tuple(v[i] for i in sorted(v)) if isinstance(v, dict) else v for k, v in out.items()}


def values_from_gains(gains: Gains) -> list[float]:
    """Each slider's gain value in ``gains`` (H and Omega: their first component)."""
    return [s.of(gains) for s in SLIDERS]


# --- scenario edits before a run -----------------------------------------------------------

#: disturbance choices: label -> the ``disturbance`` of the scenario (None: the preset's own)
DISTURBANCES: dict[str, dict[str, Any] | None] = {
    "as in the scenario": None,
    "none": {"kind": "none"},
    "Case 1: eq. (49)": {"kind": "paper-49"},
    "Case 2: eq. (50)": {"kind": "paper-50"},
    "steady current 0.2 m/s": {"kind": "current", "speed": 0.2},
    "gusty current (Gauss-Markov)": {"kind": "gauss-markov"},
}

FUNNEL_AXES = ("x", "y", "psi")
