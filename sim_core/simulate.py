"""Running a Scenario: chunked simulation with live gain changes, and a one-call form.

    sim = Simulation(scenario)
    for rows in sim.chunks(1.0):         # 1 simulated second at a time
        ...                              # rows: dict column -> array, on the record grid
        sim.set_gains(K1=(0.1, 0.1, 4))  # applied from the next chunk on
    result = sim.result()

or ``result = simulate(scenario)``. A run ends ``finished`` or ``diverged`` with a sentence a
person can read and an ``end_cause`` (:class:`~sim_core.outcome.EndCause`) a program can
read; everything recorded up to then is kept. No scenario raises an exception out of here:
numerical trouble is a status, not a traceback.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim_core import integrators as I
from sim_core import layout as L
from sim_core._types import FloatArray
from sim_core.closed_loop import EV_FUNNEL, EV_NONFINITE, EV_SWAY, check, closed_loop
from sim_core.compiled import compile_scenario, integrator_config, method_code, write_gains
from sim_core.metrics import compute_metrics, funnel_margins
from sim_core.models import MODEL_CLOSED_LOOP
from sim_core.outcome import EndCause
from sim_core.presets import csv_metadata
from sim_core.scenario import Gains, Scenario

#: The recorded columns, in order (SI units, radians); also the CSV header.
COLUMNS = (
    "t",
    "x",
    "y",
    "psi",
    "u",
    "v",
    "r",
    "x_d",
    "y_d",
    "psi_d",
    "psi_alpha",
    "e_x",
    "e_y",
    "e_psi",
    "ebar_x",
    "elow_x",
    "ebar_y",
    "elow_y",
    "ebar_psi",
    "elow_psi",
    "tau_u",
    "tau_r",
    "theta_hat",
    "m11_hat",
    "m22_hat",
    "m33_hat",
    "lambda2",
    "chi2",
    "N2",
    # added after the others (a reader of the older files finds its columns where they were)
    "sway_mismatch",
)
_AXES = ("e_x", "e_y", "e_psi")
_UNITS = ("m", "m", "rad")

# column -> (source, index): "t", state "y" or aux "a"
_SOURCE = {
    "x": ("y", L.X),
    "y": ("y", L.Y),
    "psi": ("y", L.PSI),
    "u": ("y", L.U),
    "v": ("y", L.V),
    "r": ("y", L.R),
    "x_d": ("a", L.A_XD),
    "y_d": ("a", L.A_YD),
    "psi_d": ("a", L.A_PSID),
    "psi_alpha": ("a", L.A_PSI_ALPHA),
    "e_x": ("a", L.A_E),
    "e_y": ("a", L.A_E + 1),
    "e_psi": ("a", L.A_E + 2),
    "ebar_x": ("a", L.A_EBAR),
    "elow_x": ("a", L.A_ELOW),
    "ebar_y": ("a", L.A_EBAR + 1),
    "elow_y": ("a", L.A_ELOW + 1),
    "ebar_psi": ("a", L.A_EBAR + 2),
    "elow_psi": ("a", L.A_ELOW + 2),
    "tau_u": ("a", L.A_TAU_U),
    "tau_r": ("a", L.A_TAU_R),
    "theta_hat": ("y", L.THETA_HAT),
    "m11_hat": ("y", L.MHAT0),
    "m22_hat": ("y", L.MHAT0 + 1),
    "m33_hat": ("y", L.MHAT0 + 2),
    "lambda2": ("y", L.LAMBDA2),
    "chi2": ("y", L.CHI2),
    "N2": ("a", L.A_N2),
    # X_d2 - v (m/s): the run stops when its magnitude reaches K2 (EndCause.SWAY_MISMATCH)
    "sway_mismatch": ("a", L.A_XD2_MISMATCH),
}
# where each recorded column comes from, as index arrays: Simulation.table copies them in one go
_Y_DST = np.array([i for i, c in enumerate(COLUMNS) if c != "t" and _SOURCE[c][0] == "y"])
_Y_SRC = np.array([_SOURCE[COLUMNS[i]][1] for i in _Y_DST])
_A_DST = np.array([i for i, c in enumerate(COLUMNS) if c != "t" and _SOURCE[c][0] == "a"])
_A_SRC = np.array([_SOURCE[COLUMNS[i]][1] for i in _A_DST])
_STEP_BUDGET = 200_000_000

# the end cause of each code closed_loop.check returns, and of each failure status of advance
_EVENT_CAUSES = {
    **{EV_FUNNEL + j: EndCause.FUNNEL_EXIT for j in range(3)},
    EV_SWAY: EndCause.SWAY_MISMATCH,
    EV_NONFINITE: EndCause.NON_FINITE,
}
_STATUS_CAUSES = {
    I.ST_NONFINITE: EndCause.NON_FINITE,
    I.ST_UNDERFLOW: EndCause.STEP_UNDERFLOW,
    I.ST_MAX_STEPS: EndCause.STEP_BUDGET,
}


@dataclass
class Result:
    """The outcome of a run: status, reason, recorded series, metrics and solver statistics."""

    status: str  # "finished" | "diverged" ("running" if asked mid-run)
    reason: str | None
    t_end: float  # s, simulated time reached
    data: dict[str, FloatArray]
    metrics: dict[str, float | None]
    stats: dict[str, float]
    events: list[dict[str, Any]] = field(default_factory=list)
    end_cause: EndCause | None = None  # why it ended (None if asked mid-run)

    def to_csv(self, path: str | os.PathLike[str], scenario: Scenario | None = None) -> None:
        """The series as CSV: the columns' names, then a row per record; with ``scenario``,
        first the commented lines of ``presets.csv_metadata`` (the README says how to read them)."""
        meta = csv_metadata(scenario, self.events) if scenario is not None else []
        table = np.column_stack([self.data[c] for c in COLUMNS])
        header = "\n".join([*meta, ",".join(COLUMNS)])
        np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.10g")


def initial_state(sc: Scenario, p: FloatArray, tab: FloatArray) -> FloatArray:
    """y(0), with X_d(0) = alpha(0) as (18) asks."""
    ini = sc.initial
    y = np.zeros(L.N_STATE)
    y[L.ETA] = ini.eta
    y[L.NU] = ini.nu
    y[L.LAMBDA2] = ini.lambda2
    y[L.CHI2] = ini.chi2
    y[L.MHAT] = ini.m_hat
    y[L.THETA_HAT] = ini.theta_hat
    dy = np.zeros(L.N_STATE)
    aux = np.zeros(L.N_AUX)
    closed_loop(0.0, y, p, tab, dy, aux)
    # with X_d = 0, (18) gives X_d_dot = alpha / T_d
    y[L.XD] = p[L.P_TD] * dy[L.XD]
    return y


class Simulation:
    """A run that advances in chunks and takes gain changes between them."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.p, self.tab = compile_scenario(scenario)
        self.method = method_code(scenario)
        self.t = 0.0
        self.status = "running"
        self.reason: str | None = None
        self.end_cause: EndCause | None = None  # set when the run ends, never while running
        self.events: list[dict[str, Any]] = []
        self.gains: Gains = scenario.controller.gains  # the gains now in force
        self.wall_s = 0.0
        n = int(math.floor(scenario.duration * scenario.record_rate + 1e-9)) + 1
        self.rec_t = np.arange(n) / scenario.record_rate
        self.rec_y = np.full((n, L.N_STATE), np.nan)
        self.rec_aux = np.full((n, L.N_AUX), np.nan)
        self.ist, self.fst, self.f0, self.aux, self.hist = I.start_arrays(
            self.method, scenario.integrator.h0, L.N_STATE, L.N_AUX
        )
        self.y = initial_state(scenario, self.p, self.tab)
        # row 0 is the initial state itself
        self.rec_y[0] = self.y
        closed_loop(0.0, self.y, self.p, self.tab, self.f0, self.rec_aux[0])
        self.aux[:] = self.rec_aux[0]
        self.fst[I.F_HAVE_F0] = 1.0
        self.ist[I.I_REC] = 1
        self._check_initial()

    # --- control ------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.status != "running"

    @property
    def rows_recorded(self) -> int:
        return int(self.ist[I.I_REC])

    def set_gains(self, **changes: Any) -> Gains:
        """Change gains from the next chunk on; returns the gains now in force.

        Accepts any field of :class:`~sim_core.scenario.Gains`; the new set is validated as a
        whole (out-of-range values raise pydantic's ValidationError naming the field).
        """
        current = self.gains
        new = Gains.model_validate({**current.model_dump(), **changes})
        write_gains(self.p, new)
        # the derivative carried between chunks was computed with the old gains
        self.fst[I.F_HAVE_F0] = 0.0
        self.gains = new
        self.events.append({"t": self.t, "type": "set_gains", "changes": changes})
        return new

    # --- running ------------------------------------------------------------------------

    def advance(self, seconds: float, max_steps: int | None = None) -> tuple[int, int]:
        """Simulate up to ``seconds`` more; returns the (start, stop) record rows written.

        ``max_steps``: the accepted steps this call may take (default: the run's own budget,
        far beyond any run that makes progress). A caller that shares a process among runs
        (the run service's workers) gives a smaller one so one chunk cannot hold the others
        up; a run that needs more ends with ``step_budget``. Within the budget the numbers
        are the same whatever it is."""
        start = self.rows_recorded
        if self.done:
            return start, start
        duration = self.scenario.duration
        t_end = min(duration, self.t + seconds)
        if duration - t_end <= 1e-9 * max(1.0, duration):
            t_end = duration  # chunks that add up to the duration in floats end on it
        # built per chunk: self.method may change between chunks (the benchmark does that)
        budget = _STEP_BUDGET if max_steps is None else max(1, min(_STEP_BUDGET, int(max_steps)))
        cfg = integrator_config(self.scenario.integrator, self.method, budget)
        warm_up()  # compile outside the timed part, so wall_s is integration time
        t0 = time.perf_counter()
        status, t = I.advance(
            I.Problem(MODEL_CLOSED_LOOP, self.p, self.tab),
            self.t,
            t_end,
            self.y,
            cfg,
            I.RunState(self.ist, self.fst, self.f0, self.aux, self.hist),
            I.RecordGrid(self.rec_t, self.rec_y, self.rec_aux),
        )
        self.wall_s += time.perf_counter() - t0
        self.t = t
        if status == I.ST_OK:
            if self.t >= self.scenario.duration - 1e-12:
                self.status = "finished"
                self.end_cause = EndCause.COMPLETED
        else:
            self._diverge(self._explain(status), self._cause(status))
        return start, self.rows_recorded

    def chunks(self, seconds: float = 1.0) -> Iterator[dict[str, FloatArray]]:
        """Yield the rows of each chunk of ``seconds`` simulated seconds until the run ends."""
        while not self.done:
            a, b = self.advance(seconds)
            yield self.rows(a, b)

    def rows(self, start: int = 0, stop: int | None = None) -> dict[str, FloatArray]:
        """Recorded columns for record rows [start, stop)."""
        stop = self.rows_recorded if stop is None else stop
        out = {"t": self.rec_t[start:stop]}
        for name, (src, idx) in _SOURCE.items():
            arr = self.rec_y if src == "y" else self.rec_aux
            out[name] = arr[start:stop, idx]
        return {c: out[c] for c in COLUMNS}

    def table(self, start: int = 0, stop: int | None = None) -> FloatArray:
        """Record rows [start, stop) as one (rows, len(COLUMNS)) array in COLUMNS order: the
        same numbers as :meth:`rows`, without a dict (the run service's workers stream it)."""
        stop = self.rows_recorded if stop is None else stop
        out = np.empty((max(0, stop - start), len(COLUMNS)))
        out[:, 0] = self.rec_t[start:stop]
        out[:, _Y_DST] = self.rec_y[start:stop][:, _Y_SRC]
        out[:, _A_DST] = self.rec_aux[start:stop][:, _A_SRC]
        return out

    def run(self) -> Result:
        while not self.done:
            self.advance(self.scenario.duration)
        return self.result()

    def result(self) -> Result:
        data = self.rows()
        metrics = compute_metrics(data, self.scenario.duration)
        # the sway mismatch |X_d2 - v|, what fails first in the paper's cases
        mismatch = np.abs(data["sway_mismatch"])
        mismatch = mismatch[np.isfinite(mismatch)]
        metrics["max_abs_sway_mismatch"] = float(mismatch.max()) if len(mismatch) else None
        end = self._end_margin() if self.status == "diverged" else None
        least = metrics["min_funnel_margin"]
        if end is not None and (least is None or end < least):
            metrics["min_funnel_margin"] = end
        return Result(
            status=self.status,
            reason=self.reason,
            t_end=self.t,
            data=data,
            metrics=metrics,
            stats=self.stats(),
            events=list(self.events),
            end_cause=self.end_cause,
        )

    def stats(self) -> dict[str, float]:
        return {
            "steps": int(self.ist[I.I_STEPS]),
            "rejected": int(self.ist[I.I_REJECTED]),
            "rhs_evals": int(self.ist[I.I_RHS]),
            "jacobians": int(self.ist[I.I_JAC]),
            "method_switches": int(self.ist[I.I_SWITCHES]),
            "wall_s": self.wall_s,
        }

    # --- endings ------------------------------------------------------------------------

    def _diverge(self, reason: str, cause: EndCause) -> None:
        self.status = "diverged"
        self.reason = reason
        self.end_cause = cause

    def _check_initial(self) -> None:
        code = check(0.0, self.y, self.aux, self.p)
        if code != 0:
            self._diverge(self._event_sentence(code, 0.0, initial=True), self._event_cause(code))

    def _cause(self, status: int) -> EndCause:
        """The end cause of a failure status of :func:`~sim_core.integrators.advance`."""
        if status == I.ST_EVENT:
            return self._event_cause(int(self.ist[I.I_EVENT]))
        return _STATUS_CAUSES.get(status, EndCause.ERROR)  # no other status exists

    @staticmethod
    def _event_cause(code: int) -> EndCause:
        # closed_loop.check returns no other code; one would be a bug, told in the sentence
        return _EVENT_CAUSES.get(code, EndCause.ERROR)

    def _explain(self, status: int) -> str:
        t = self.t
        if status == I.ST_EVENT:
            return self._event_sentence(int(self.ist[I.I_EVENT]), t)
        if status == I.ST_NONFINITE:
            return f"the state became non-finite at t = {t:.3f} s; the run stopped."
        if status == I.ST_MAX_STEPS:
            return f"the integrator ran out of its step budget at t = {t:.3f} s; the run stopped."
        # underflow: say what was at its limit, if anything was
        h = self.fst[I.F_H]
        base = (
            f"the integrator's step size fell to {h:.1e} s (h_min = "
            f"{self.scenario.integrator.h_min:.0e} s) at t = {t:.3f} s"
        )
        causes = []
        near = self._nearest_bound()
        if near is not None:
            causes.append(near)
        mismatch, k2 = abs(self.aux[L.A_XD2_MISMATCH]), self.p[L.P_K2]
        if mismatch >= 0.9 * k2:
            causes.append(
                f"the sway mismatch |X_d2 - v| = {mismatch:.4g} m/s had reached "
                f"{mismatch / k2:.0%} of K2 = {k2:.4g} m/s"
            )
        if causes:
            return base + ": " + "; ".join(causes) + ". The run stopped."
        return base + "; the closed loop is too stiff to follow. The run stopped."

    def _end_margin(self) -> float | None:
        """The funnel margin (sim_core.metrics) of the state the run is in now. A run stopped
        by an event ends between two record rows, at the state that reached its bound: the
        rows alone gave every funnel_exit run a margin above 0. None if not finite."""
        a = self.aux
        with np.errstate(invalid="ignore", divide="ignore"):
            margins = funnel_margins(
                a[L.A_E : L.A_E + 3], a[L.A_EBAR : L.A_EBAR + 3], a[L.A_ELOW : L.A_ELOW + 3]
            )
        return float(margins.min()) if np.isfinite(margins).all() else None

    def _nearest_bound(self) -> str | None:
        a = self.aux
        for j, (name, unit) in enumerate(zip(_AXES, _UNITS)):
            e, hi, lo = a[L.A_E + j], a[L.A_EBAR + j], a[L.A_ELOW + j]
            width = hi + lo
            if min(hi - e, e + lo) < 1e-2 * width:
                return f"{name} = {e:.4g} {unit} was at its funnel bound"
        return None

    def _event_sentence(self, code: int, t: float, initial: bool = False) -> str:
        a = self.aux
        when = "at the start (t = 0 s)" if initial else f"at t = {t:.3f} s"
        if EV_FUNNEL <= code < EV_FUNNEL + 3:
            j = code - EV_FUNNEL
            e, hi, lo = a[L.A_E + j], a[L.A_EBAR + j], a[L.A_ELOW + j]
            side, bound = ("upper", hi) if e >= 0 else ("lower", -lo)
            verb = "is outside" if initial else "reached"
            return (
                f"{_AXES[j]} {verb} its {side} funnel bound {when} ({_AXES[j]} = {e:.4g} "
                f"{_UNITS[j]}, bound {bound:.4g} {_UNITS[j]}); the run stopped."
            )
        if code == EV_SWAY:
            mismatch = a[L.A_XD2_MISMATCH]
            return (
                f"the desired sway velocity outran the additional control {when}: "
                f"|X_d2 - v| = {abs(mismatch):.4g} m/s reached K2 = {self.p[L.P_K2]:.4g} "
                "m/s, so zbar2_2 can no longer be zeroed and e_y will leave its funnel; "
                "the run stopped."
            )
        if code == EV_NONFINITE:
            return f"the state became non-finite {when}; the run stopped."
        return f"the model stopped the run {when} (code {code})."


_COMPILED = False


def warm_up() -> None:
    """Compile the integrator for the closed loop once per process (a few seconds)."""
    global _COMPILED
    if _COMPILED:
        return
    _COMPILED = True
    Simulation(Scenario(duration=0.002)).advance(0.002)


def simulate(scenario: Scenario) -> Result:
    """Run a scenario to its end (or divergence) and return the Result."""
    return Simulation(scenario).run()


def chunk_seconds(duration: float) -> float:
    """The simulated time `auv-ppc run` advances at a time (its progress line's unit), s: a
    hundredth of the run, at least a second.

    A chunk's end ends an integrator step, so a run in these chunks is bit-for-bit the same
    as `auv-ppc run`'s, and a hair (an ulp-level perturbation, then the loop's chatter) from
    one :func:`simulate` call; the studies run their samples this way, so that `auv-ppc run`
    with a sample's values reproduces its KPIs exactly.
    """
    return max(1.0, duration / 100)


def simulate_chunked(scenario: Scenario) -> Result:
    """Run a scenario to its end in the chunks of :func:`chunk_seconds`, as `auv-ppc run` does."""
    sim = Simulation(scenario)
    step = chunk_seconds(scenario.duration)
    while not sim.done:
        sim.advance(step)
    return sim.result()
