"""The Studies tab of the plot panel (expert mode): a sweep or Monte Carlo study over one or
two Scenario fields, its outcome as a map, and a gain tune with its best-so-far curve.

Every study and tune goes through the tab's :class:`web.studies.Studies`, on the
:class:`server.studies.StudyService` the dashboard was started with (the same object the
REST routes call), never the ``studies`` package directly. What the tab shows:

* **Study:** a preset and its duration; one or two axes (a dotted Scenario path from
  ``web.study_inputs.AXES``), each a grid (lo, hi, points) or a Monte Carlo draw (uniform on lo, hi);
  draws per grid point; a seed. Run, then a progress bar and the fraction held with its
  95 % (Wilson) interval in words.
* **The outcome:** two axes, a heat map; one axis, a scatter of a chosen KPI against it
  (``web.study_maps``).
* **Replay:** viser's plots and images report no clicks, so a cell of the map is picked from
  the list under it ("Cell to replay": each cell by its axis values, with its value), which
  puts the cell's worst sample in "Replay sample" (a sample may be entered by its index too),
  and "Replay in 3D" plays it as the tab's live run (the session's play-scenario callback).
* **Tune:** one gain with a range (log-uniform optional), an objective and a trial count;
  a uPlot curve of each trial's objective and the best so far; "Run with these gains" plays
  the best as a live run.

A browser tab that goes away cancels the study and the tune it started (as it stops its runs);
what they stored is kept, and the same spec resumes them.

viser calls the callbacks on its threads; every call into the service is scheduled on the
server's event loop, and the streams are read there. What the inputs describe is read by
``web.study_inputs``, what the tab says by ``web.study_words``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Coroutine
from concurrent.futures import Future
from typing import Any

import viser
from pydantic import ValidationError

from server.exceptions import RunError
from server.studies import (
    Final,
    JobKind,
    SampleStored,
    StudyService,
    StudyView,
    TrialDone,
    TrialView,
    TuneView,
)
from sim_core.errors import describe
from sim_core.scenario import Scenario
from studies.spec import Study
from studies.tune import TuneSpec
from web import study_maps, study_words
from web.studies import Studies
from web.study_panel import NO_CELL, StudiesPanel
from web.writes import OwnWrites, set_value

log = logging.getLogger("auv_ppc.web")

#: the map is redrawn at most this often while samples arrive, seconds
REDRAW_S = 0.5

#: the session's callback that plays a scenario as the tab's live run: (scenario, label)
Play = Callable[[Scenario, str], Any]


class StudiesTab(StudiesPanel):
    """The Studies tab (its elements: ``StudiesPanel``) and the state of its study and tune
    (one browser tab's)."""

    def __init__(
        self,
        gui: viser.GuiApi,
        container: Any,
        studies: Studies | None,
        loop: asyncio.AbstractEventLoop,
        play: Play | None,
    ):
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
        self._cells: dict[str, study_maps.Cell] = {}  # the cell list's lines -> their cells
        self._own = OwnWrites()  # the tab's own writes to the cell list (its lines redrawn)
        super().__init__(gui, container)
        self.run_btn.on_click(lambda _: self._spawn(self._run_study()))
        self.cancel_btn.on_click(lambda _: self._spawn(self._cancel(self.study_id)))
        self.colour_by.on_update(lambda _: self._spawn(self._draw_async(force=True)))
        self.cell_pick.on_update(lambda _: self._cell_picked())
        self.replay_btn.on_click(lambda _: self._spawn(self._replay(int(self.replay_k.value))))
        self.tune_btn.on_click(lambda _: self._spawn(self._run_tune()))
        self.tune_cancel_btn.on_click(lambda _: self._spawn(self._cancel(self.tune_id, "tune")))
        self.best_btn.on_click(lambda _: self._spawn(self._play_best()))
        if studies is None:
            self.study_md.content = "Studies are not available on this server."
            self.run_btn.disabled = self.tune_btn.disabled = True

    # --- plumbing --------------------------------------------------------------------------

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
        self._list_cells(())
        self.cancel_btn.disabled = False
        self.run_btn.disabled = True
        self.replay_btn.disabled = True
        set_value(self.progress, 100.0 * created.stored / max(1, created.total))
        self.study_md.content = study_words.study_starting(created.id, created.total)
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
        self.study_md.content = study_words.study_progress(self.study_id, stored, total, self.samples)

    async def _finished(self, final: Final) -> None:
        view = final.view
        if isinstance(view, StudyView):
            set_value(self.progress, 100.0 * view.stored / max(1, view.total))
        self.cancel_btn.disabled = True
        self.run_btn.disabled = False
        self.replay_btn.disabled = not self.samples
        # "Done" last: whoever reads it (a person, a test on another thread) finds the
        # buttons already as they are after the study
        self.study_md.content = study_words.study_ended(final)
        await self._draw_async(force=True)

    async def _draw_async(self, force: bool = False) -> None:
        now = self.loop.time()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        if self.study is None or not self.samples:
            return
        # drawn off the loop: matplotlib takes a tenth of a second or more, which every other
        # tab and request would wait for
        shown = await asyncio.to_thread(
            study_maps.outcome, self.study, dict(self.samples), self.colour_by.value
        )
        self.show(shown)

    def show(self, shown: study_maps.Outcome | None) -> None:
        """The outcome map of the samples so far (``study_maps.outcome``)."""
        if shown is None:
            return
        if shown.image is not None:
            self.map_img.image = shown.image
            self.map_img.label = shown.title  # the KPI it is coloured by, not "Outcome"
            self.map_img.visible = True
            self.scatter.visible = False
        elif shown.scatter is not None:
            self.scatter.data = shown.scatter
            self.scatter.title = shown.title
            self.scatter.visible = True
            self.map_img.visible = False
        self.map_md.content = shown.caption
        self._list_cells(shown.cells)

    def _list_cells(self, cells: tuple[study_maps.Cell, ...]) -> None:
        """The cell list's lines for the map as drawn; the cell picked stays picked (its
        line changes as its samples arrive), and nothing of the tab's own is a pick."""
        was = self._cells.get(self.cell_pick.value)
        self._cells = {c.line: c for c in cells}
        with self._own.held():
            self.cell_pick.options = (NO_CELL, *self._cells)
            same = next((c.line for c in cells if was is not None and c.place == was.place), None)
            if same is not None:
                set_value(self.cell_pick, same)

    def _cell_picked(self) -> None:
        """A cell picked by the person: its sample into Replay sample."""
        cell = self._cells.get(self.cell_pick.value)
        if cell is not None and not self._own.active:
            set_value(self.replay_k, cell.sample)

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
        self.tune_md.content = study_words.tune_starting(created.id, spec.trials)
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
                    self.tune_md.content = study_words.tune_progress(
                        len(self.trials), total, msg.trial.best, msg.trial.why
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
            self.best_btn.disabled = False
        self.tune_md.content = study_words.tune_ended(view)

    def _draw_curve(self) -> None:
        if self.trials:
            self.curve.data = study_maps.curve_data(self.trials)

    async def _play_best(self) -> None:
        if self.studies is None or self.tune_id is None:
            return
        try:
            sc = await self.studies.best_scenario(self.tune_id)
        except RunError as exc:
            self.tune_md.content = f"**Cannot run:** {exc.detail}"
            return
        self._play(sc, f"tuned gains ({self.tune_id})")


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
