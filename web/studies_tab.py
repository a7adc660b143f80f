"""The Studies tab of the plot panel (expert mode): a sweep or Monte Carlo study over one or
two Scenario fields, its outcome as a map, and a gain tune with its best-so-far curve.

Every study and tune goes through the tab's :class:`web.studies.Studies`, on the
:class:`server.studies.StudyService` the dashboard was started with (the same object the
REST routes call), never the ``studies`` package directly. What the tab shows:

* **Study:** a preset and its duration; one or two axes (a dotted Scenario path from
  :data:`AXES`), each a grid (lo, hi, points) or a Monte Carlo draw (uniform on lo, hi);
  draws per grid point; a seed. Run, then a progress bar and the fraction held with its
  95 % (Wilson) interval in words.
* **The outcome:** two axes, a heat map (an image rendered here with numpy: one cell per
  grid point, or per bin of a drawn axis; green held ... red not held, or a chosen KPI from
  dark to light, grey where no sample fell); one axis, a scatter of a chosen KPI against it
  (held green, not held red).
* **Replay:** viser's plots and images report no clicks, so a sample is chosen by its index
  ("Replay sample", shown in the map's caption and the results table) and "Replay in 3D"
  plays it as the tab's live run (the session's play-scenario callback).
* **Tune:** one gain with a range (log-uniform optional), an objective and a trial count;
  a uPlot curve of each trial's objective and the best so far; "Run with these gains" plays
  the best as a live run.

A browser tab that goes away cancels the study and the tune it started (as it stops its runs);
what they stored is kept, and the same spec resumes them.

viser calls the callbacks on its threads; every call into the service is scheduled on the
server's event loop, and the streams are read there.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Coroutine
from concurrent.futures import Future
from typing import Any

import numpy as np
import viser
from pydantic import ValidationError

from server.exceptions import RunError
from server.studies import (
    Final,
    JobKind,
    JobStatus,
    SampleStored,
    StudyService,
    StudyView,
    TrialDone,
    TrialView,
    TuneView,
    held_words,
)
from sim_core.errors import describe
from sim_core.presets import preset_names
from sim_core.scenario import Scenario
from studies.spec import GridAxis, NormalAxis, Study, UniformAxis
from studies.tune import TuneSpec
from web.studies import Studies

log = logging.getLogger("auv_ppc.web")

#: the axes a study of the tab may vary: (dotted Scenario path, its default lo, hi)
AXES: dict[str, tuple[float, float]] = {
    "disturbance.speed": (0.0, 0.4),
    "disturbance.direction": (0.0, 3.14),
    "vehicle.mass_scale.0": (0.7, 1.3),
    "vehicle.mass_scale.1": (0.7, 1.3),
    "vehicle.mass_scale.2": (0.7, 1.3),
    "controller.gains.K2": (20.0, 200.0),
    "controller.gains.gamma": (10.0, 100.0),
    "controller.gains.K1.0": (0.05, 0.5),
    "controller.gains.K1.1": (0.05, 0.5),
    "controller.gains.K1.2": (0.05, 0.5),
    "duration": (5.0, 60.0),
}
NO_AXIS = "(none)"
GRID, UNIFORM = "grid", "Monte Carlo (uniform)"
#: the gains a tune of the tab may search, with a default range
TUNE_GAINS: dict[str, tuple[float, float]] = {
    "controller.gains.K2": (20.0, 2000.0),
    "controller.gains.gamma": (5.0, 200.0),
    "controller.gains.K1.0": (0.02, 1.0),
    "controller.gains.K1.2": (0.02, 1.0),
}
OBJECTIVES = ("iae_norm", "input_energy", "int_tau_u_sq", "int_tau_r_sq")
#: what a map may be coloured by: held, or a numeric KPI
COLOUR_BY = ("held", "min_funnel_margin", "iae_norm", "max_abs_tau_u_after_1s", "int_tau_u_sq", "t_end")
#: cells of a drawn (uniform) axis in the heat map
BINS = 8
MAP_PX = 320  # the heat map's side, pixels (before the cell borders)
HELD_RGB = np.array([46, 160, 67], dtype=float)
NOT_HELD_RGB = np.array([208, 48, 48], dtype=float)
LOW_RGB = np.array([40, 40, 120], dtype=float)
HIGH_RGB = np.array([250, 220, 60], dtype=float)
EMPTY_RGB = np.array([215, 215, 215], dtype=float)
#: the map is redrawn at most this often while samples arrive, seconds
REDRAW_S = 0.5

#: the session's callback that plays a scenario as the tab's live run: (scenario, label)
Play = Callable[[Scenario, str], Any]


# --- the maps (pure: numpy in, pixels or plot data out) --------------------------------------


def grid_edges(values: list[float]) -> np.ndarray:
    """The edges of a grid axis's cells: halfway between its (sorted) values."""
    v = np.unique(np.asarray(values, dtype=float))
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mids = (v[:-1] + v[1:]) / 2
    return np.concatenate([[v[0] - (v[1] - v[0]) / 2], mids, [v[-1] + (v[-1] - v[-2]) / 2]])


def bin_edges(lo: float, hi: float, n: int = BINS) -> np.ndarray:
    """The edges of a drawn axis's cells: ``n`` bins of [lo, hi]."""
    if hi <= lo:
        return np.array([lo - 0.5, lo + 0.5])
    return np.linspace(lo, hi, n + 1)


def axis_edges(axis: GridAxis | UniformAxis | NormalAxis) -> np.ndarray:
    """The cells of a study's axis in its map (a grid's values are numbers here)."""
    if isinstance(axis, GridAxis):
        return grid_edges([_number(v) for v in axis.grid])
    lo, hi = axis.uniform if isinstance(axis, UniformAxis) else axis.bounds
    return bin_edges(lo, hi)


def cell_index(edges: np.ndarray, x: float) -> int:
    """The cell of ``x`` (clamped to the outer cells)."""
    i = int(np.searchsorted(edges, x, side="right")) - 1
    return min(max(i, 0), len(edges) - 2)


def ramp(f: float, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return low + (high - low) * min(max(f, 0.0), 1.0)


def heat_map(
    xs: np.ndarray, ys: np.ndarray, values: np.ndarray, x_edges: np.ndarray, y_edges: np.ndarray, held: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The mean of ``values`` per cell (NaN where no sample fell) and its RGB image (uint8,
    axis 1 left to right, axis 2 bottom to top; cells apart by a white line). ``held``:
    ``values`` are 0/1 (the fraction held, red to green); else a KPI, dark to light over its
    range."""
    nx, ny = len(x_edges) - 1, len(y_edges) - 1
    total = np.zeros((ny, nx))
    count = np.zeros((ny, nx))
    for x, y, v in zip(xs, ys, values):
        if not math.isfinite(v):
            continue
        i, j = cell_index(x_edges, x), cell_index(y_edges, y)
        total[j, i] += v
        count[j, i] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    finite = mean[np.isfinite(mean)]
    lo, hi = (0.0, 1.0) if held or not finite.size else (float(finite.min()), float(finite.max()))
    span = hi - lo if hi > lo else 1.0
    cell = max(8, MAP_PX // max(nx, ny))
    img = np.full((ny * cell, nx * cell, 3), 255, dtype=np.uint8)
    for j in range(ny):
        for i in range(nx):
            m = mean[j, i]
            if not math.isfinite(m):
                rgb = EMPTY_RGB
            elif held:
                rgb = ramp(m, NOT_HELD_RGB, HELD_RGB)
            else:
                rgb = ramp((m - lo) / span, LOW_RGB, HIGH_RGB)
            row = ny - 1 - j  # axis 2 upwards
            img[row * cell + 1 : (row + 1) * cell - 1, i * cell + 1 : (i + 1) * cell - 1] = rgb.astype(
                np.uint8
            )
    return mean, img


def scatter_data(xs: np.ndarray, ys: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, ...]:
    """uPlot data of a one-axis study: x sorted, then the KPI of the held samples and of the
    others (NaN where a sample is in the other series)."""
    order = np.argsort(xs, kind="stable")
    x, y, h = xs[order], ys[order], held[order]
    return x, np.where(h, y, np.nan), np.where(h, np.nan, y)


def set_value(handle: Any, value: Any) -> None:
    """``handle.value = value``: viser 1.1's input handles redeclare ``value`` without the
    setter their base class has, so mypy reads the (working) assignment as read-only."""
    handle.value = value


def _number(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and v is not None else math.nan


# --- the tab ------------------------------------------------------------------------------------


class StudiesTab:
    """The Studies tab's handles and the state of its study and tune (one tab's)."""

    def __init__(
        self,
        gui: viser.GuiApi,
        container: Any,
        studies: Studies | None,
        loop: asyncio.AbstractEventLoop,
        play: Play | None,
    ):
        self.gui = gui
        self.studies = studies  # None: this server has no study service
        self.loop = loop
        self.play = play
        self.closed = False
        self.study: Study | None = None
        self.study_id: str | None = None
        self.tune_spec: TuneSpec | None = None
        self.tune_id: str | None = None
        self.samples: dict[int, tuple[dict[str, Any], dict[str, Any]]] = {}
        self.trials: list[TrialView] = []
        self.best_params: dict[str, float] | None = None
        self._last_draw = 0.0
        self._tasks: set[asyncio.Task[None]] = set()
        with container:
            self.demo_note = gui.add_markdown(
                "Studies run many simulations at once: turn **Demo mode** off to use them."
            )
            self.folder = gui.add_folder("Study", expand_by_default=True)
            with self.folder:
                self._build_study()
            self.tune_folder = gui.add_folder("Tune gains", expand_by_default=False)
            with self.tune_folder:
                self._build_tune()
        if studies is None:
            self.study_md.content = "Studies are not available on this server."
            self.run_btn.disabled = self.tune_btn.disabled = True

    # --- building ------------------------------------------------------------------------

    def _build_study(self) -> None:
        gui = self.gui
        names = preset_names()
        self.preset = gui.add_dropdown(
            "Preset", tuple(names), initial_value="demo-sinusoid" if "demo-sinusoid" in names else names[0]
        )
        self.duration = gui.add_number("Run length (s)", 20.0, min=1.0, max=3600.0, step=1.0)
        self.axis_in = []
        for k, default in enumerate(("disturbance.speed", "vehicle.mass_scale.0")):
            options = tuple(AXES) if k == 0 else (NO_AXIS, *AXES)
            path = gui.add_dropdown(f"Axis {k + 1}", options, initial_value=default)
            kind = gui.add_dropdown(f"Axis {k + 1} kind", (GRID, UNIFORM), initial_value=GRID)
            rng = gui.add_vector2(f"Axis {k + 1} lo, hi", AXES[default], step=0.01)
            points = gui.add_number(f"Axis {k + 1} points", 3, min=1, max=50, step=1)

            def moved(_: Any, path: Any = path, rng: Any = rng) -> None:
                if path.value in AXES:
                    set_value(rng, AXES[path.value])

            path.on_update(moved)
            self.axis_in.append((path, kind, rng, points))
        self.draws = gui.add_number(
            "Draws per point", 1, min=1, max=1000, step=1, hint="Monte Carlo draws at each grid point"
        )
        self.seed = gui.add_number("Study seed", 0, min=0, max=2**31 - 1, step=1)
        # how many runs Run will start, as the inputs stand (the server's own reading of them)
        self.size_md = gui.add_markdown(self.size_text())
        for handle in (*(h for axis in self.axis_in for h in axis), self.draws):
            handle.on_update(lambda _: setattr(self.size_md, "content", self.size_text()))
        self.run_btn = gui.add_button("Run study", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.cancel_btn = gui.add_button(
            "Cancel study", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
        )
        self.progress = gui.add_progress_bar(0.0)
        self.study_md = gui.add_markdown("No study yet.")
        self.colour_by = gui.add_dropdown("Colour / plot by", COLOUR_BY, initial_value="held")
        self.map_img = gui.add_image(np.full((8, 8, 3), 255, dtype=np.uint8), label="Outcome", visible=False)
        self.scatter = gui.add_uplot(
            (np.array([0.0, 1.0]), np.array([np.nan, np.nan]), np.array([np.nan, np.nan])),
            (
                {"label": "axis"},
                _points_series("held", "#2ea043"),
                _points_series("not held", "#d03030"),
            ),
            title="KPI against the axis",
            aspect=1.6,
            scales={"x": {"time": False}},
            visible=False,
        )
        self.map_md = gui.add_markdown("")
        self.replay_k = gui.add_number("Replay sample", 0, min=0, max=100_000, step=1)
        self.replay_btn = gui.add_button(
            "Replay in 3D",
            icon=viser.Icon.PLAYER_TRACK_NEXT,
            disabled=True,
            hint="play that sample as a live run",
        )
        self.run_btn.on_click(lambda _: self._spawn(self._run_study()))
        self.cancel_btn.on_click(lambda _: self._spawn(self._cancel(self.study_id)))
        self.colour_by.on_update(lambda _: self._spawn(self._draw_async(force=True)))
        self.replay_btn.on_click(lambda _: self._spawn(self._replay(int(self.replay_k.value))))

    def _build_tune(self) -> None:
        gui = self.gui
        self.tune_gain = gui.add_dropdown("Gain", tuple(TUNE_GAINS), initial_value="controller.gains.K2")
        self.tune_range = gui.add_vector2("Gain low, high", TUNE_GAINS["controller.gains.K2"], step=0.01)
        self.tune_log = gui.add_checkbox("Log scale", True)
        self.tune_objective = gui.add_dropdown("Objective", OBJECTIVES, initial_value="iae_norm")
        self.tune_trials = gui.add_number("Trials", 10, min=1, max=1000, step=1)
        self.tune_btn = gui.add_button("Tune", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.tune_cancel_btn = gui.add_button("Cancel tune", color="red", disabled=True)
        self.tune_progress = gui.add_progress_bar(0.0)
        self.tune_md = gui.add_markdown("The tune uses the preset and duration above.")
        self.curve = gui.add_uplot(
            (np.array([0.0, 1.0]), np.array([np.nan, np.nan]), np.array([np.nan, np.nan])),
            (
                {"label": "trial"},
                _points_series("objective", "#888888"),
                {"label": "best so far", "stroke": "#1e6ee6", "width": 2},
            ),
            title="Best so far",
            aspect=1.8,
            scales={"x": {"time": False}},
        )
        self.best_btn = gui.add_button("Run with these gains", icon=viser.Icon.PLAYER_PLAY, disabled=True)

        def gain_moved(_: Any) -> None:
            set_value(self.tune_range, TUNE_GAINS[self.tune_gain.value])

        self.tune_gain.on_update(gain_moved)
        self.tune_btn.on_click(lambda _: self._spawn(self._run_tune()))
        self.tune_cancel_btn.on_click(lambda _: self._spawn(self._cancel(self.tune_id, "tune")))
        self.best_btn.on_click(lambda _: self._spawn(self._play_best()))

    # --- plumbing --------------------------------------------------------------------------

    def set_demo(self, on: bool) -> None:
        """Studies are for expert mode: in demo mode the tab holds a note only."""
        self.demo_note.visible = on
        self.folder.visible = not on
        self.tune_folder.visible = not on

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)

        def done(f: Future[None]) -> None:
            exc = f.exception()
            if exc is not None:
                log.warning("studies tab action failed: %r", exc)
                self.study_md.content = f"**Error:** {getattr(exc, 'detail', None) or exc}"

        fut.add_done_callback(done)

    def _task(self, coro: Coroutine[Any, Any, None]) -> None:  # on the event loop
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def close(self) -> None:
        """The browser tab went away: stop reading, and cancel what this tab runs."""
        self.closed = True
        for task in list(self._tasks):
            self.loop.call_soon_threadsafe(task.cancel)
        if self.studies is not None:
            mine: tuple[tuple[JobKind, str | None], ...] = (("study", self.study_id), ("tune", self.tune_id))
            for kind, job_id in mine:
                if job_id is not None:
                    coro = self.studies.cancel_quietly(kind, job_id)
                    asyncio.run_coroutine_threadsafe(coro, self.loop)

    # --- a study ---------------------------------------------------------------------------

    def size_text(self) -> str:
        """ "Run starts 2 x 2 = 4 samples": the grid's points per axis times the draws."""
        factors = [
            max(1, int(points.value))
            for path, kind, _, points in self.axis_in
            if path.value != NO_AXIS and kind.value == GRID
        ]
        draws = max(1, int(self.draws.value))
        if draws > 1 or not factors:
            factors.append(draws)
        return f"Run starts {' x '.join(map(str, factors))} = {math.prod(factors)} samples."

    def spec(self) -> Study:
        """The Study the inputs describe (ValidationError naming the field)."""
        axes: dict[str, Any] = {}
        for path, kind, rng, points in self.axis_in:
            if path.value == NO_AXIS:
                continue
            lo, hi = (float(v) for v in rng.value)
            if kind.value == GRID:
                n = max(1, int(points.value))
                values = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
                axes[path.value] = {"grid": [round(float(v), 12) for v in values]}
            else:
                axes[path.value] = {"uniform": [lo, hi]}
        body = {
            "base": {"preset": self.preset.value, "set": {"duration": float(self.duration.value)}},
            "axes": axes,
            "samples": max(1, int(self.draws.value)),
            "seed": max(0, int(self.seed.value)),
            "name": "dashboard study",
        }
        return Study.model_validate(body)

    async def _run_study(self) -> None:
        assert self.studies is not None
        try:
            study = self.spec()
        except ValidationError as exc:
            self.study_md.content = "**Cannot run:** " + "; ".join(describe(exc))
            return
        try:
            created = await self.studies.create_study(study)
        except RunError as exc:
            self.study_md.content = f"**Cannot run:** {exc.detail}"
            return
        self.study, self.study_id = study, created.id
        self.samples = {}
        self.cancel_btn.disabled = False
        self.run_btn.disabled = True
        self.replay_btn.disabled = True
        set_value(self.progress, 100.0 * created.stored / max(1, created.total))
        self.study_md.content = f"Study `{created.id}`: starting ({created.total} samples)."
        self._task(self._follow_study(created.id))

    async def _follow_study(self, study_id: str) -> None:
        assert self.studies is not None
        hello, sub = await self.studies.subscribe("study", study_id)
        try:
            if isinstance(hello.view, StudyView) and hello.view.stored:  # resumed: what is stored
                table = await self.studies.results(study_id)
                cols = table.columns
                n_values = len(self.study.columns) if self.study is not None else 0
                for row in table.rows:
                    values = dict(zip(cols[1 : 1 + n_values], row[1 : 1 + n_values]))
                    kpis = dict(zip(cols[1 + n_values :], row[1 + n_values :]))
                    self.samples[int(row[0])] = (values, kpis)
            while not self.closed:
                msg = await sub.get()
                if msg is None:
                    break
                if isinstance(msg, SampleStored):
                    self.samples[msg.index] = (msg.values, msg.kpis)
                    self._progress(msg.stored, msg.total)
                    await self._draw_async()
                elif isinstance(msg, Final):
                    await self._finished(msg)
        finally:
            self.studies.unsubscribe(study_id, sub)

    def _progress(self, stored: int, total: int) -> None:
        set_value(self.progress, min(100.0, 100.0 * stored / max(1, total)))
        held = sum(1 for _, kp in self.samples.values() if kp.get("held"))
        words = held_words(held, len(self.samples))
        self.study_md.content = f"Study `{self.study_id}`: **{stored} of {total}** samples; {words}."

    async def _finished(self, final: Final) -> None:
        view = final.view
        if isinstance(view, StudyView):
            set_value(self.progress, 100.0 * view.stored / max(1, view.total))
            text = view.summary.text
            if view.status == JobStatus.FINISHED:
                self.study_md.content = f"**Done** (`{view.id}`, {view.total} samples): {text}."
            else:
                self.study_md.content = (
                    f"Study `{view.id}` **{view.status}** at {view.stored} of {view.total}: {text}."
                )
            if view.error:
                self.study_md.content += f"\n\n{view.error}"
        else:  # its view could not be read
            self.study_md.content = f"Study `{final.id}` **failed**: {final.error}"
        self.cancel_btn.disabled = True
        self.run_btn.disabled = False
        self.replay_btn.disabled = not self.samples
        await self._draw_async(force=True)

    async def _draw_async(self, force: bool = False) -> None:
        now = self.loop.time()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        self.draw()

    def draw(self) -> None:
        """The outcome map of the samples so far."""
        study = self.study
        if study is None or not self.samples:
            return
        axes = list(study.axes)
        indices = sorted(self.samples)
        by = self.colour_by.value
        held = np.array([bool(self.samples[k][1].get("held")) for k in indices])
        if by == "held":
            value = held.astype(float)
        else:
            value = np.array([_number(self.samples[k][1].get(by)) for k in indices])
        coords = [np.array([_number(self.samples[k][0].get(p)) for k in indices]) for p in axes]
        if len(axes) >= 2:
            edges = [axis_edges(study.axes[p]) for p in axes[:2]]
            _, img = heat_map(coords[0], coords[1], value, edges[0], edges[1], held=by == "held")
            self.map_img.image = img
            self.map_img.visible = True
            self.scatter.visible = False
            what = "green: held, red: not held" if by == "held" else f"{by}: dark low, light high"
            self.map_md.content = (
                f"Heat map ({what}; grey: no sample): **{axes[0]}** left to right "
                f"({edges[0][0]:.3g} to {edges[0][-1]:.3g}), **{axes[1]}** bottom to top "
                f"({edges[1][0]:.3g} to {edges[1][-1]:.3g}). Samples 0 to {study.n_samples - 1}: "
                "the last axis fastest; enter one under Replay sample."
            )
        elif len(axes) == 1:
            y = held.astype(float) if by == "held" else value
            self.scatter.data = scatter_data(coords[0], y, held)
            self.scatter.title = f"{by} against {axes[0]}"
            self.scatter.visible = True
            self.map_img.visible = False
            self.map_md.content = (
                f"Each point a sample: green held, red not held. Samples 0 to {study.n_samples - 1}."
            )

    async def _replay(self, index: int) -> None:
        if self.studies is None or self.study_id is None:
            return
        try:
            sc = await self.studies.sample_scenario(self.study_id, index)
        except RunError as exc:
            self.map_md.content = f"**Cannot replay:** {exc.detail}"
            return
        self._play(sc, f"study {self.study_id} sample {index}")

    def _play(self, sc: Scenario, label: str) -> None:
        if self.play is None:
            self.map_md.content = "Replay needs the dashboard's live run (not available here)."
            return
        result = self.play(sc, label)
        if asyncio.iscoroutine(result):
            self._task(result)

    async def _cancel(self, job_id: str | None, kind: JobKind = "study") -> None:
        if self.studies is None or job_id is None:
            return
        try:
            await self.studies.cancel(kind, job_id)
        except RunError as exc:
            self.study_md.content = f"**Cannot cancel:** {exc.detail}"

    # --- a tune ----------------------------------------------------------------------------

    def tune_body(self) -> TuneSpec:
        lo, hi = (float(v) for v in self.tune_range.value)
        body = {
            "scenarios": [{"preset": self.preset.value, "set": {"duration": float(self.duration.value)}}],
            "params": {self.tune_gain.value: {"low": lo, "high": hi, "log": bool(self.tune_log.value)}},
            "objective": self.tune_objective.value,
            "trials": max(1, int(self.tune_trials.value)),
            "seed": max(0, int(self.seed.value)),
        }
        return TuneSpec.model_validate(body)

    async def _run_tune(self) -> None:
        assert self.studies is not None
        try:
            spec = self.tune_body()
        except ValidationError as exc:
            self.tune_md.content = "**Cannot tune:** " + "; ".join(describe(exc))
            return
        try:
            created = await self.studies.create_tune(spec)
        except RunError as exc:
            self.tune_md.content = f"**Cannot tune:** {exc.detail}"
            return
        self.tune_spec, self.tune_id = spec, created.id
        self.trials = []
        self.best_params = None
        self.tune_btn.disabled = True
        self.tune_cancel_btn.disabled = False
        self.best_btn.disabled = True
        set_value(self.tune_progress, 0.0)
        self.tune_md.content = f"Tune `{created.id}`: starting ({spec.trials} trials)."
        self._task(self._follow_tune(created.id, spec.trials))

    async def _follow_tune(self, tune_id: str, total: int) -> None:
        assert self.studies is not None
        _, sub = await self.studies.subscribe("tune", tune_id)
        try:
            while not self.closed:
                msg = await sub.get()
                if msg is None:
                    break
                if isinstance(msg, TrialDone):
                    self.trials.append(msg.trial)
                    set_value(self.tune_progress, min(100.0, 100.0 * len(self.trials) / total))
                    self._draw_curve()
                    best = msg.trial.best
                    self.tune_md.content = f"Trial {len(self.trials)} of {total}; best so far " + (
                        f"**{best:.4g}**." if best is not None else "none feasible yet."
                    )
                elif isinstance(msg, Final):
                    self._tune_ended(msg)
        finally:
            self.studies.unsubscribe(tune_id, sub)

    def _tune_ended(self, final: Final) -> None:
        self.tune_btn.disabled = False
        self.tune_cancel_btn.disabled = True
        view = final.view
        if not isinstance(view, TuneView):  # its view could not be read
            self.tune_md.content = f"**Failed:** {final.error}"
            return
        self.trials = list(view.trials)
        self._draw_curve()
        best = view.best
        if best is not None and best.objective is not None:
            self.best_params = best.params
            gains = ", ".join(f"{p} = {v:.4g}" for p, v in best.params.items())
            self.tune_md.content = (
                f"**{view.status.capitalize()}:** best {view.objective} "
                f"{best.objective:.4g} at trial {best.trial}: {gains}."
            )
            self.best_btn.disabled = False
        else:
            self.tune_md.content = f"**{view.status.capitalize()}:** no trial held every funnel."

    def _draw_curve(self) -> None:
        if not self.trials:
            return
        t = np.array([float(m.trial) for m in self.trials])
        obj = np.array([_number(m.objective) for m in self.trials])
        best = np.array([_number(m.best) for m in self.trials])
        if len(t) == 1:  # uPlot needs two x values to draw an axis
            t, obj, best = np.append(t, t[0] + 1), np.append(obj, np.nan), np.append(best, np.nan)
        self.curve.data = (t, obj, best)

    async def _play_best(self) -> None:
        if self.studies is None or self.tune_id is None:
            return
        try:
            sc = await self.studies.best_scenario(self.tune_id)
        except RunError as exc:
            self.tune_md.content = f"**Cannot run:** {exc.detail}"
            return
        self._play(sc, f"tuned gains ({self.tune_id})")


def _points_series(label: str, colour: str) -> Any:
    """A uPlot series drawn as points only (no line)."""
    return {
        "label": label,
        "stroke": "rgba(0,0,0,0)",
        "points": {"show": True, "size": 7, "space": 0, "stroke": colour, "fill": colour},
    }


def build(
    gui: viser.GuiApi,
    panel: Any,
    studies: StudyService | None,
    loop: asyncio.AbstractEventLoop,
    play: Play | None,
    client_key: str | None = None,
) -> StudiesTab:
    """The Studies tab in the plot panel's tab group ``panel``, on ``studies`` (None: the
    tab says studies are not available) as the browser ``client_key``."""
    tab = panel.add_tab("Studies", viser.Icon.GRID_DOTS)
    return StudiesTab(gui, tab, None if studies is None else Studies(studies, client_key), loop, play)
