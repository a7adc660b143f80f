"""One browser tab: its GUI, its scene nodes, its runs (``Session(dashboard, client)``).

viser calls GUI callbacks on its own threads; the run manager lives on the FastAPI event
loop. Callbacks therefore hand coroutines to that loop (``_spawn``), and the consumer task
of a run (on that loop) updates the viser handles, at most ``UPDATE_HZ`` times a second.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time

import numpy as np
import viser

from server.schemas import RunOptions
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import Gains
from web import view
from web.view import COL

log = logging.getLogger("auv_ppc.web")

UPDATE_HZ = 10.0
GAIN_COALESCE_S = 0.15  # slider changes within this long go to the run as one set_gains
WINDOW_S = 60.0  # rolling window of the plots, simulated seconds
MAX_POINTS = 600
SPEEDS = {"1x": 1.0, "2x": 2.0, "5x": 5.0, "10x": 10.0, "20x": 20.0, "50x": 50.0, "max": "max"}
LAW_COLOURS = {"ppc": (30, 110, 230), "com": (230, 120, 20)}
# an empty chart (no rows) is drawn without its x axis by viser's uPlot panel, and stays so
PLACEHOLDER = np.array([0.0, 1.0])
X_NOT_TIME = {"x": {"time": False}}
LAW_STROKES = {"ppc": "#1e6ee6", "com": "#e67814"}

# gain sliders: (field, component or None, label, min, max, step)
SLIDERS = [
    ("K1", 0, "K1 x", 0.001, 10.0, 0.001), ("K1", 1, "K1 y", 0.001, 10.0, 0.001),
    ("K1", 2, "K1 psi", 0.001, 10.0, 0.001),
    ("K2", None, "K2", 1.0, 5000.0, 1.0),
    ("K3", 0, "K3 1", 0.01, 100.0, 0.01), ("K3", 1, "K3 2", 0.0, 100.0, 0.01),
    ("K3", 2, "K3 3", 0.01, 100.0, 0.01), ("K3", 3, "K3 4", 0.0, 100.0, 0.01),
    ("K3", 4, "K3 5", 0.01, 100.0, 0.01),
    ("gamma", None, "gamma", 0.1, 200.0, 0.1), ("gamma_chi", None, "gamma_chi", 0.01, 10.0, 0.01),
    ("Gamma", None, "Gamma", 0.01, 500.0, 0.01), ("sigma", None, "sigma", 0.0001, 0.1, 0.0001),
    ("H", None, "H (all j)", 0.1, 500.0, 0.1), ("Omega", None, "Omega (all j)", 0.0001, 0.1, 0.0001),
    ("delta", None, "delta (m^2)", 0.005, 5.0, 0.005),
]


class Track:
    """The rows received for one run, kept in chunks (no per-row array growth)."""

    def __init__(self, run_id: str, law: str):
        self.run_id, self.law = run_id, law
        self.chunks: list[np.ndarray] = []
        self.drawn = 0  # rows already drawn as trail
        self.trail_chunks = 0
        self.status = "queued"
        self.reason: str | None = None
        self.t = 0.0
        self.metrics: dict | None = None
        self.final = False
        self._rows: np.ndarray | None = None

    def add(self, rows: np.ndarray) -> None:
        self.chunks.append(np.asarray(rows, dtype=np.float64))
        self._rows = None

    @property
    def rows(self) -> np.ndarray:
        if self._rows is None:
            self._rows = (np.concatenate(self.chunks) if self.chunks
                          else np.zeros((0, len(COL))))
            self.chunks = [self._rows]
        return self._rows


class Session:
    def __init__(self, dashboard, client: viser.ClientHandle):
        self.dash = dashboard
        self.manager = dashboard.manager
        self.loop: asyncio.AbstractEventLoop = dashboard.loop
        self.client = client
        self.tracks: dict[str, Track] = {}
        self.tasks: list[asyncio.Task] = []
        self.paused = False
        self.closed = False
        self._last_draw = 0.0
        self._suppress_gain_events = False
        self._pending_gains: dict = {}
        self._pending_lock = threading.Lock()
        self._flush_scheduled = False
        self._build_scene()
        self._build_gui()
        self._load_preset_gains()

    # --- plumbing ---------------------------------------------------------------------

    def _spawn(self, coro) -> None:
        """Run ``coro`` on the server's event loop (from a viser callback thread)."""
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)

        def done(f):
            exc = f.exception()
            if exc is not None:
                log.warning("dashboard action failed: %r", exc)
                self._say(f"**Error:** {getattr(exc, 'detail', None) or exc}")

        fut.add_done_callback(done)

    def close(self) -> None:
        self.closed = True
        ids = [t.run_id for t in self.tracks.values() if not t.final]
        for task in self.tasks:
            self.loop.call_soon_threadsafe(task.cancel)
        for rid in ids:  # a tab that goes away stops its runs
            asyncio.run_coroutine_threadsafe(self._cancel(rid), self.loop)

    async def _cancel(self, run_id: str) -> None:
        try:
            await self.manager.cancel(run_id)
        except Exception:  # already ended
            pass

    def _say(self, text: str) -> None:
        self.status_md.content = text

    # --- scene ------------------------------------------------------------------------

    def _build_scene(self) -> None:
        scene = self.client.scene
        self.grid = None
        verts, faces = view.hull_mesh()
        self.vehicles = {}
        for law in ("ppc", "com"):
            frame = scene.add_frame(f"/world/{law}/vehicle", show_axes=False, visible=(law == "ppc"))
            scene.add_mesh_simple(f"/world/{law}/vehicle/hull", verts, faces,
                                  color=LAW_COLOURS[law], flat_shading=False)
            scene.add_line_segments(f"/world/{law}/vehicle/heading",
                                    np.array([[[1.5, 0, 0], [4.0, 0, 0]]], dtype=np.float32),
                                    colors=LAW_COLOURS[law], thickness=0.12)
            self.vehicles[law] = frame
        self.ref_point = scene.add_icosphere("/world/reference/point", radius=0.35,
                                             color=(200, 30, 160))
        self.funnel = None
        self.follow_offset = np.array([-4.0, -16.0, 24.0])

    def _remove(self, name: str) -> None:
        handle = self._nodes.pop(name, None)
        if handle is not None:
            handle.remove()

    # --- GUI --------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.client.gui
        self._nodes: dict[str, object] = {}
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        with gui.add_folder("Run"):
            self.caption = gui.add_markdown(
                "**Pick a scenario and press Run.** The blue hull is the vehicle, the pink "
                "ball the point it must follow, the coloured box the region the errors must stay "
                "in (green: well inside, red: at the bound). Drag a gain slider while it runs.")
            names = [n for n in view.PRESET_LABELS if n in preset_names()]
            self.preset = gui.add_dropdown("Scenario", tuple(view.PRESET_LABELS[n] for n in names),
                                           initial_value=view.PRESET_LABELS["demo-sinusoid"])
            self._label_to_preset = {view.PRESET_LABELS[n]: n for n in names}
            self.run_btn = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
            self.pause_btn = gui.add_button("Pause", disabled=True, icon=viser.Icon.PLAYER_PAUSE)
            self.stop_btn = gui.add_button("Stop", disabled=True, color="red",
                                           icon=viser.Icon.PLAYER_STOP)
            self.reset_btn = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="10x")
            self.compare = gui.add_checkbox("Compare with (51)", False,
                                            hint="run the comparison law beside the paper's law")
            self.follow = gui.add_checkbox("Follow camera", True)
            self.sim_time = gui.add_number("Sim time (s)", 0.0, disabled=True, step=0.01)
            self.progress = gui.add_progress_bar(0.0)
            self.status_md = gui.add_markdown("Ready.")
        with gui.add_folder("Plots"):
            self.plots = self._build_plots()
        with gui.add_folder("Gains", expand_by_default=False):
            self.gain_inputs = self._build_gains()
            self.reset_gains_btn = gui.add_button("Reset to paper")
        with gui.add_folder("Results"):
            self.metrics_md = gui.add_markdown(view.metrics_table({}))
            self.links_md = gui.add_markdown("")

        self.run_btn.on_click(lambda _: self._spawn(self._run()))
        self.stop_btn.on_click(lambda _: self._spawn(self._stop()))
        self.pause_btn.on_click(lambda _: self._spawn(self._pause()))
        self.reset_btn.on_click(lambda _: self._spawn(self._reset()))
        self.speed.on_update(lambda _: self._spawn(self._set_speed()))
        self.preset.on_update(lambda _: self._load_preset_gains())
        self.reset_gains_btn.on_click(lambda _: self._reset_gains())

    def _build_plots(self) -> dict:
        gui = self.client.gui
        empty = PLACEHOLDER
        plots = {}

        def bounded(name, title):
            series = ({"label": "t (s)"}, {"label": name, "stroke": LAW_STROKES["ppc"], "width": 2},
                      {"label": "bound", "stroke": "#d03030", "dash": [6, 4], "width": 1},
                      {"label": "bound", "stroke": "#d03030", "dash": [6, 4], "width": 1},
                      {"label": f"{name} (51)", "stroke": LAW_STROKES["com"], "width": 1.5})
            return gui.add_uplot((empty,) * 5, series, title=title, aspect=2.0,
                                 legend={"show": False}, scales=X_NOT_TIME)

        plots["e_x"] = bounded("e_x", "e_x (m) in its funnel")
        plots["e_y"] = bounded("e_y", "e_y (m) in its funnel")
        plots["e_psi"] = bounded("e_psi", "e_psi (rad) in its funnel")

        def lines(title, names, colours):
            series = ({"label": "t (s)"},) + tuple(
                {"label": n, "stroke": c, "width": 1.5} for n, c in zip(names, colours))
            return gui.add_uplot((empty,) * (len(names) + 1), series, title=title, aspect=2.0,
                                 scales=X_NOT_TIME)

        plots["tau"] = lines("tau_u (N), tau_r (N m)", ("tau_u", "tau_r"), ("#1e6ee6", "#20a050"))
        plots["est"] = lines("Theta_hat, m11_hat, m33_hat", ("theta_hat", "m11_hat", "m33_hat"),
                             ("#8030c0", "#1e6ee6", "#20a050"))
        plots["nuss"] = lines("N(chi2), chi2", ("N2", "chi2"), ("#c03030", "#606060"))
        return plots

    def _build_gains(self) -> list:
        gui = self.client.gui
        inputs = []
        for field, comp, label, lo, hi, step in SLIDERS:
            h = gui.add_slider(label, min=lo, max=hi, step=step, initial_value=lo)
            h.on_update(lambda _, f=field: self._gain_changed(f))
            inputs.append((field, comp, h))
        return inputs

    # --- gains ------------------------------------------------------------------------

    def _preset_name(self) -> str:
        return self._label_to_preset[self.preset.value]

    def _set_gain_inputs(self, gains: Gains) -> None:
        self._suppress_gain_events = True
        try:
            for field, comp, h in self.gain_inputs:
                v = getattr(gains, field)
                v = float(v[comp if comp is not None else 0] if isinstance(v, tuple) else v)
                if v > h.max:
                    h.max = v
                if v < h.min:
                    h.min = v
                h.value = v
        finally:
            self._suppress_gain_events = False

    def _draw_reference(self, sc) -> None:
        """Ground grid sized to the path, the whole reference path, the camera on its start."""
        scene = self.client.scene
        path = view.reference_path(sc)
        lo, hi = path.min(axis=0), path.max(axis=0)
        centre, extent = (lo + hi) / 2, float(max(hi - lo)) + 40.0
        self.grid = scene.add_grid("/world/grid", width=extent, height=extent, plane="xy",
                                   cell_size=5.0, section_size=25.0,
                                   position=(float(centre[0]), float(centre[1]), -0.3))
        pts = np.c_[path, np.full(len(path), -0.05)].astype(np.float32)
        scene.add_line_segments("/world/reference/path", np.stack([pts[:-1], pts[1:]], axis=1),
                                colors=(200, 30, 160), thickness=0.08)
        start = np.array([path[0, 0], path[0, 1], 0.0])
        self.ref_point.position = tuple(start)
        x0, y0, psi0 = sc.initial.eta
        for frame in self.vehicles.values():
            frame.position = (float(x0), float(y0), 0.0)
            frame.wxyz = view.yaw_wxyz(float(psi0))
        if self.follow.value:
            self.client.camera.look_at = start
            self.client.camera.position = start + self.follow_offset

    def _load_preset_gains(self) -> None:
        sc = load_preset(self._preset_name())
        self._draw_reference(sc)
        self._set_gain_inputs(sc.controller.gains)
        self.sim_time.value = 0.0

    def _reset_gains(self) -> None:
        self._set_gain_inputs(Gains())
        self._gain_changed("*")

    def gains_from_inputs(self) -> dict:
        out: dict = {}
        for field, comp, h in self.gain_inputs:
            if comp is None:
                out[field] = (h.value,) * 3 if field in ("H", "Omega") else h.value
            else:
                out.setdefault(field, {})[comp] = h.value
        for k, v in list(out.items()):
            if isinstance(v, dict):
                out[k] = tuple(v[i] for i in sorted(v))
        return out

    def _gain_changed(self, field: str) -> None:
        """A slider moved: coalesce the changes of the next GAIN_COALESCE_S, then send them.

        Dragging a slider fires an update per step; one set_gains per drag burst keeps the
        run's event log (bounded per run) readable and the worker's control pipe quiet.
        """
        if self._suppress_gain_events:
            return
        gains = self.gains_from_inputs()
        changes = gains if field == "*" else {field: gains[field]}
        with self._pending_lock:
            self._pending_gains.update(changes)
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
        self.loop.call_soon_threadsafe(self.loop.call_later, GAIN_COALESCE_S, self._flush_gains)

    def _flush_gains(self) -> None:  # on the event loop
        with self._pending_lock:
            changes, self._pending_gains = self._pending_gains, {}
            self._flush_scheduled = False
        live = [t for t in self.tracks.values() if t.status == "running"]
        for t in live:
            task = self.loop.create_task(self.manager.control(t.run_id, "set_gains", changes))
            task.add_done_callback(self._report_failure)

    def _report_failure(self, fut) -> None:
        if not fut.cancelled() and fut.exception() is not None:
            exc = fut.exception()
            self._say(f"**Error:** {getattr(exc, 'detail', None) or exc}")

    # --- run controls -----------------------------------------------------------------

    async def _run(self) -> None:
        await self._stop(quiet=True)
        self._reset_view()
        sc = load_preset(self._preset_name())
        gains = Gains.model_validate(self.gains_from_inputs())
        sc = sc.model_copy(update={"controller": sc.controller.model_copy(update={"gains": gains})})
        options = RunOptions(speed=SPEEDS[self.speed.value])
        if self.compare.value:
            pair = [with_overrides(sc, {"controller.law": law}) for law in ("ppc", "com")]
            runs = await self.manager.create_many(pair, options, group=None)
            views = [{"id": r.id} for r in runs]
            laws = ["ppc", "com"]
        else:
            views = [await self.manager.create(sc, options)]
            laws = [sc.controller.law]
        self.duration = sc.duration
        for v, law in zip(views, laws):
            track = Track(v["id"], law)
            self.tracks[v["id"]] = track
            sub = await self.manager.subscribe(v["id"])
            self.tasks.append(asyncio.create_task(self._consume(track, sub)))
        self.vehicles["com"].visible = "com" in laws and len(laws) == 2
        for e in ("e_x", "e_y", "e_psi"):
            h = self.plots[e]
            h.series = h.series[:4] + ({**h.series[4], "show": len(laws) == 2},)
        self.paused = False
        self.run_btn.disabled = True
        self.stop_btn.disabled = False
        self.pause_btn.disabled = False
        self.pause_btn.label = "Pause"
        beside = " beside the comparison law." if len(laws) > 1 else "."
        self._say(f"Running **{self.preset.value}**{beside}")
        ids = ", ".join(f"`{v['id']}`" for v in views)
        self.links_md.content = f"Run {ids}: downloads when it ends."

    async def _stop(self, quiet: bool = False) -> None:
        for t in list(self.tracks.values()):
            if not t.final:
                await self._cancel(t.run_id)

    async def _pause(self) -> None:
        live = [t for t in self.tracks.values() if not t.final]
        kind = "resume" if self.paused else "pause"
        for t in live:
            try:
                await self.manager.control(t.run_id, kind)
            except Exception as exc:  # ended meanwhile
                log.info("dashboard %s: %s", kind, exc)
        self.paused = not self.paused
        self.pause_btn.label = "Resume" if self.paused else "Pause"

    async def _set_speed(self) -> None:
        for t in self.tracks.values():
            if not t.final and t.status in ("running", "paused"):
                try:
                    await self.manager.control(t.run_id, "speed", SPEEDS[self.speed.value])
                except Exception as exc:
                    log.info("dashboard speed: %s", exc)

    async def _reset(self) -> None:
        await self._stop(quiet=True)
        self._reset_view()
        self._load_preset_gains()
        self._say("Ready.")

    def _reset_view(self) -> None:
        for task in self.tasks:
            task.cancel()
        self.tasks.clear()
        for name in list(self._nodes):
            self._remove(name)
        if self.funnel is not None:
            self.funnel.remove()
            self.funnel = None
        self.tracks.clear()
        self.vehicles["com"].visible = False
        empty = PLACEHOLDER
        for h in self.plots.values():
            h.data = (empty,) * len(h.data)
        self.sim_time.value = 0.0
        self.progress.value = 0.0
        self.metrics_md.content = view.metrics_table({})
        self.links_md.content = ""
        self.run_btn.disabled = False
        self.stop_btn.disabled = True
        self.pause_btn.disabled = True

    # --- streaming --------------------------------------------------------------------

    async def _consume(self, track: Track, sub) -> None:
        try:
            async for msg in sub:
                if self.closed:
                    return
                if msg.type == "frames" and msg.rows is not None and len(msg.rows):
                    track.add(msg.rows)
                    track.t = float(msg.t_sim if msg.t_sim is not None else msg.rows[-1, COL["t"]])
                    if track.status == "queued":
                        track.status = "running"
                elif msg.type == "status":
                    track.status = msg.body.get("status", track.status)
                    track.reason = msg.body.get("reason")
                    if msg.body.get("metrics") is not None:
                        track.metrics = msg.body["metrics"]
                    if msg.final or msg.body.get("final"):
                        track.final = True
                elif msg.type == "hello":
                    track.status = msg.body.get("status", track.status)
                now = time.monotonic()
                if track.final or now - self._last_draw >= 1.0 / UPDATE_HZ:
                    self._last_draw = now
                    self._draw()
                if track.final:
                    break
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("dashboard: stream of run %s failed", track.run_id)
        finally:
            track.final = track.final or track.status not in ("queued", "running", "paused")
            if not self.closed:
                self._draw()
                self._maybe_done()

    def _maybe_done(self) -> None:
        if not self.tracks or not all(t.final for t in self.tracks.values()):
            return
        self.run_btn.disabled = False
        self.stop_btn.disabled = True
        self.pause_btn.disabled = True
        self.pause_btn.label = "Pause"
        self.paused = False
        words = [view.status_sentence(t.status, t.reason, t.t, t.law) for t in self.tracks.values()]
        self._say("\n\n".join(words))
        self.metrics_md.content = view.metrics_table(
            {t.law: t.metrics or {} for t in self.tracks.values()})
        self.links_md.content = "  \n".join(
            f"{'paper (32)' if t.law == 'ppc' else 'comparison (51)'}: "
            f"[CSV](/api/runs/{t.run_id}/data.csv) · [JSON](/api/runs/{t.run_id}/data.json)"
            for t in self.tracks.values())

    def _draw(self) -> None:
        tracks = list(self.tracks.values())
        if not tracks:
            return
        scene = self.client.scene
        with self.client.atomic():
            main = tracks[0]
            for track in tracks:
                rows = track.rows
                if not len(rows):
                    continue
                last = rows[-1]
                frame = self.vehicles[track.law]
                frame.position = (float(last[COL["x"]]), float(last[COL["y"]]), 0.0)
                frame.wxyz = view.yaw_wxyz(float(last[COL["psi"]]))
                # trail in chunks: the rows since the last chunk, joined to it
                start = max(0, track.drawn - 1)
                if len(rows) - start >= 2:
                    pts = np.stack([rows[start:, COL["x"]], rows[start:, COL["y"]],
                                    np.zeros(len(rows) - start)], axis=1)
                    pts = pts[np.all(np.isfinite(pts), axis=1)]
                    if len(pts) >= 2:
                        segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                        name = f"/world/{track.law}/trail/{track.trail_chunks}"
                        self._nodes[name] = scene.add_line_segments(
                            name, segs, colors=LAW_COLOURS[track.law], thickness=0.12)
                        track.trail_chunks += 1
                    track.drawn = len(rows)
            rows = main.rows
            if len(rows):
                last = rows[-1]
                xd, yd = float(last[COL["x_d"]]), float(last[COL["y_d"]])
                if math.isfinite(xd) and math.isfinite(yd):
                    self.ref_point.position = (xd, yd, 0.0)
                    centre, size, c = view.funnel_box(last)
                    if all(math.isfinite(v) for v in (*centre, *size)) and min(size) > 0:
                        dims = (size[0], size[1], 0.08)
                        pos = (centre[0], centre[1], -0.1)
                        if self.funnel is None:
                            self.funnel = scene.add_box(
                                "/world/reference/funnel", color=view.closeness_color(c),
                                dimensions=dims, position=pos, opacity=0.35,
                                cast_shadow=False, receive_shadow=False)
                        else:
                            self.funnel.dimensions = dims
                            self.funnel.position = pos
                            self.funnel.color = view.closeness_color(c)
                    if self.follow.value:
                        target = np.array([float(last[COL["x"]]), float(last[COL["y"]]), 0.0])
                        if np.all(np.isfinite(target)):
                            self.client.camera.look_at = target
                            self.client.camera.position = target + self.follow_offset
                self.sim_time.value = round(main.t, 2)
                dur = getattr(self, "duration", None) or 1.0
                self.progress.value = float(min(100.0, 100.0 * main.t / dur))
                self._update_plots()

    def _update_plots(self) -> None:
        tracks = list(self.tracks.values())
        main = tracks[0]
        other = tracks[1] if len(tracks) > 1 else None
        rows = main.rows
        idx = view.rolling_window(rows[:, COL["t"]], WINDOW_S, MAX_POINTS)
        r = rows[idx]
        f = view.finite
        t = f(r[:, COL["t"]])
        if other is not None and len(other.rows):
            orow = other.rows
            ot = orow[:, COL["t"]]
        for axis in ("x", "y", "psi"):
            e = f"e_{axis}"
            # an all-NaN series stops uPlot drawing the chart: without a comparison run the
            # (hidden) comparison series repeats e
            cmp = f(r[:, COL[e]])
            if other is not None and len(other.rows):
                cmp = np.interp(t, ot, orow[:, COL[e]], left=np.nan, right=np.nan)
            self.plots[e].data = (t, f(r[:, COL[e]]), f(r[:, COL[f"ebar_{axis}"]]),
                                  f(-r[:, COL[f"elow_{axis}"]]), f(cmp))
        self.plots["tau"].data = (t, f(r[:, COL["tau_u"]]), f(r[:, COL["tau_r"]]))
        self.plots["est"].data = (t, f(r[:, COL["theta_hat"]]), f(r[:, COL["m11_hat"]]),
                                  f(r[:, COL["m33_hat"]]))
        self.plots["nuss"].data = (t, f(r[:, COL["N2"]]), f(r[:, COL["chi2"]]))
