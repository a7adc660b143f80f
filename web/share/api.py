"""The shared outputs over REST: an extension of the service's app (:class:`Sharing`).

    GET /api/runs/{id}/animation.mp4, .webm, .gif   ?from=&to=&fps=&speed=&width=&height=
    GET /api/runs/{id}/replay.html                  ?fps=
    GET /api/runs/{id}/report.html

(``/video.mp4`` and ``/video.gif``, the first names, answer as ``/animation.*`` do; they are
left out of the OpenAPI page.) Each is drawn from the stored run (with its compare partner)
in a process of its own (:mod:`web.share.jobs`: never on the server's threads, whose Python
would hold the event loop up), at most ``max_concurrent_renders`` at once: one more is a 429
whose sentence names the setting. What is drawn is kept on disk in ``DATA_DIR/renders``, one file
per run, output and options (and the version of the drawing), so asking again is served
from the file; the files' total is held under ``render_cache_mb`` by deleting the least
recently served. A request that is refused (an unknown run, 404; one not ended, 409; an
option out of its range or a query parameter it does not take, 422 naming it) is refused
before anything is drawn or written.

Here and not in ``server/``: what is drawn is the dashboard's (``web.share``), and the
service does not import the dashboard (README, "Layout"). The composition root mounts this
extension whether or not the dashboard itself is served.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from server.app import Services
from server.exceptions import InvalidInput, RunError
from server.model import MAX_ID_LENGTH, ErrorDetail, RunView
from server.quotas import Slots
from server.service import RunService
from server.settings import Settings
from web.share import jobs
from web.share import replay_html as replay
from web.share.jobs import Job, RenderFailed, RenderProcesses
from web.share.source import LIVE, VideoOptions, bounded, check_ended, load, video_options
from web.share.video import MEDIA_TYPES

log = logging.getLogger("auv_ppc.share")

#: part of every cache key: a change to what is drawn is a new file, never a stale one
RENDER_VERSION = 1
#: rows read of a run for a video or a replay at least (evenly thinned beyond; the frames
#: ask for more where they need them)
MIN_ROWS = 50_000


class RenderCache:
    """Rendered files under one directory, their total held under ``limit_bytes`` by
    deleting the least recently served (a hit refreshes a file's modification time)."""

    def __init__(self, directory: Path, limit_bytes: int):
        self.directory = directory
        self.limit_bytes = limit_bytes

    def path(self, run_id: str, key: str, ext: str) -> Path:
        digest = hashlib.sha256(key.encode()).hexdigest()[:20]
        return self.directory / f"{run_id}-{digest}.{ext}"

    def sweep(self) -> None:
        """Delete the partial files a server stopped mid-render left (at start)."""
        for p in self.directory.glob("*.part*"):
            p.unlink(missing_ok=True)

    def hit(self, path: Path) -> bool:
        try:
            os.utime(path)
        except OSError:
            return False
        return True

    def files(self) -> list[tuple[float, int, Path]]:
        """(modified, bytes, path) of every finished file, oldest first."""
        out = []
        for p in self.directory.glob("*.*"):
            if ".part" in p.name:
                continue
            try:
                st = p.stat()
            except OSError:
                continue
            out.append((st.st_mtime, st.st_size, p))
        return sorted(out)

    def used_bytes(self) -> int:
        return sum(size for _, size, _ in self.files())

    def trim(self, keep: Path) -> None:
        """Delete the oldest files until the total fits (``keep``, just served, stays)."""
        files = self.files()
        total = sum(size for _, size, _ in files)
        for _, size, p in files:
            if total <= self.limit_bytes:
                break
            if p == keep:
                continue
            p.unlink(missing_ok=True)
            total -= size


class RenderError(RunError):
    """A render's process failed or died (500): the server keeps serving, nothing is kept."""

    status_code = 500


class ShareService:
    """Renders shared outputs of stored runs in processes of their own (:mod:`web.share.jobs`),
    at most ``max_concurrent_renders`` at once, cached on disk."""

    def __init__(self, runs: RunService, settings: Settings):
        self.runs = runs
        self.settings = settings
        self.cache = RenderCache(settings.render_cache_dir, int(settings.render_cache_mb * 2**20))
        self.cache.sweep()
        self.slots = Slots(
            settings.max_concurrent_renders, "max_concurrent_renders", "renders", doing="drawing"
        )
        self.processes = RenderProcesses(settings.max_concurrent_renders)
        self._pending: dict[Path, asyncio.Future[None]] = {}

    def close(self) -> None:
        self.processes.close()

    async def _members(self, run_id: str) -> list[RunView]:
        asked = await self.runs.get(run_id)  # NotFound: 404
        check_ended(asked)  # Conflict: 409
        group = await self.runs.group(asked.group) if asked.group else [asked]
        for member in group:
            if member.status in LIVE:
                check_ended(member)
        return group

    async def render(
        self,
        run_id: str,
        what: str,
        ext: str,
        check: Callable[[float], int | None],
        job: Job,
        *args: Any,
    ) -> Path:
        """The file of output ``what`` (its options in the name) of a run: from the cache,
        or drawn by ``job(shared, path, *args)`` in a render process. ``check(t_end)``
        refuses bad options (InvalidInput) before anything is read or written, and returns
        the rows a run needs (None: all)."""
        members = await self._members(run_id)
        end = max(m.progress.t for m in members)
        keep = check(end)
        state = ";".join(f"{m.id}:{m.status}:{m.progress.rows}:{m.finished}" for m in members)
        path = self.cache.path(run_id, f"v{RENDER_VERSION}|{what}|{state}", ext)
        if self.cache.hit(path):
            return path
        pending = self._pending.get(path)
        if pending is not None:  # the same file is being drawn: wait for it, no second slot
            await asyncio.shield(pending)
            return path
        release = self.slots.acquire()  # LimitExceeded: 429 naming max_concurrent_renders
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._pending[path] = done
        try:
            shared = await load(self.runs, run_id, keep=keep)
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                await self.processes.run(job, shared, path, *args)
            except RenderFailed as exc:
                raise RenderError(f"run {run_id}: {exc}; nothing was kept, try again") from exc
            done.set_result(None)
        except BaseException as exc:
            done.set_exception(exc)
            done.exception()  # retrieved: a waiter re-raises it, none is fine too
            raise
        finally:
            release()
            self._pending.pop(path, None)
        self.cache.trim(keep=path)
        return path

    def _rows_for(self, end: float, frames_per_sim_s: float) -> int:
        return max(MIN_ROWS, math.ceil(end * frames_per_sim_s) + 1)

    async def video(self, run_id: str, options: VideoOptions) -> Path:
        def check(end: float) -> int:
            n = len(options.times(end))  # InvalidInput: from, to
            limit = self.settings.max_video_frames
            if n > limit:
                raise InvalidInput(
                    [
                        (
                            ("query",),
                            f"the video would have {n:,} frames, more than this server draws "
                            f"(max_video_frames = {limit:,}): ask a shorter window, a higher speed "
                            "or fewer frames per second",
                        )
                    ]
                )
            return self._rows_for(end, options.fps / options.speed * 2)

        return await self.render(
            run_id, f"video|{options.key()}", options.format, check, jobs.video_job, options
        )

    async def replay(self, run_id: str, fps: float) -> Path:
        def check(end: float) -> int:
            return self._rows_for(end, fps * 2)

        return await self.render(run_id, f"replay|fps={fps}", "html", check, jobs.replay_job, fps)

    async def report(self, run_id: str) -> Path:
        return await self.render(run_id, "report", "report.html", lambda end: None, jobs.report_job)


RunId = Annotated[str, PathParam(max_length=MAX_ID_LENGTH, description="the run's id")]
_REFUSALS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorDetail, "description": "no such run"},
    409: {"model": ErrorDetail, "description": "the run has not ended (queued, running or paused)"},
    422: {"description": "an option out of its range: names it, its range and the value given"},
    429: {"model": ErrorDetail, "description": "max_concurrent_renders are being drawn (Retry-After)"},
}


From = Annotated[
    float | None, Query(alias="from", description="start of the window, simulated s (default 0)")
]
To = Annotated[float | None, Query(description="end of the window, simulated s (default: the run's end)")]
Fps = Annotated[float | None, Query(description="frames per second of video, 1 .. 60 (default 30)")]
Speed = Annotated[
    float | None, Query(description="simulated seconds per second of video, 0.1 .. 100 (default 1)")
]
Width = Annotated[int | None, Query(description="pixels, 320 .. 1920 (default 1280)")]
Height = Annotated[int | None, Query(description="pixels, 240 .. 1080 (default 720)")]


class Sharing:
    """The extension: the routes above, and the render service while the app runs."""

    def __init__(self) -> None:
        self.service: ShareService | None = None

    def install(self, app: FastAPI) -> None:
        app.include_router(build_router(self))

    async def start(self, services: Services) -> None:
        self.service = ShareService(services.runs, services.runs.settings)

    async def stop(self) -> None:
        if self.service is not None:
            self.service.close()

    def running(self) -> ShareService:
        if self.service is None:
            raise RunError("the server is starting or stopping; try again in a moment")
        return self.service


#: the query parameters a video takes
VIDEO_QUERY = {"from", "to", "fps", "speed", "width", "height"}


def only_query(request: Request, allowed: set[str]) -> None:
    """InvalidInput (422) naming each query parameter the endpoint does not take (a
    misspelt ``?fsp=`` would otherwise be dropped silently, and the default drawn)."""
    unknown = sorted(set(request.query_params) - allowed)
    if unknown:
        takes = ", ".join(sorted(allowed)) if allowed else "none"
        said = f"is not a parameter of this endpoint (it takes: {takes})"
        raise InvalidInput([(("query", name), said) for name in unknown])


def _file(path: Path, media_type: str, filename: str) -> FileResponse:
    return FileResponse(path, media_type=media_type, filename=filename, content_disposition_type="inline")


def build_router(sharing: Sharing) -> APIRouter:
    router = APIRouter(prefix="/api/runs", tags=["sharing"])

    def add_video(fmt: str, summary: str, doc: str) -> None:
        """``/{run_id}/animation.{fmt}`` (and its first name, ``video.{fmt}``, unlisted):
        one endpoint per format, the same query."""

        async def endpoint(
            request: Request,
            run_id: RunId,
            t_from: From = None,
            to: To = None,
            fps: Fps = None,
            speed: Speed = None,
            width: Width = None,
            height: Height = None,
        ) -> FileResponse:
            only_query(request, VIDEO_QUERY)
            query = {"from": t_from, "to": to, "fps": fps, "speed": speed, "width": width, "height": height}
            options = video_options({**query, "format": fmt})  # 422 before anything is read
            path = await sharing.running().video(run_id, options)
            return _file(path, MEDIA_TYPES[fmt], f"run-{run_id}.{fmt}")

        endpoint.__doc__ = doc
        for stem, listed in (("animation", True), ("video", False)):
            router.add_api_route(
                f"/{{run_id}}/{stem}.{fmt}",
                endpoint,
                methods=["GET"],
                name=f"{stem}_{fmt}",
                response_class=FileResponse,
                responses={200: {"content": {MEDIA_TYPES[fmt]: {}}}, **_REFUSALS},
                summary=summary,
                include_in_schema=listed,
            )

    add_video(
        "mp4",
        "The run as an MP4 video (H.264)",
        "The plane seen from above (vehicle, reference, funnel region, trail), e_x, e_y and e_psi "
        "in their bounds, and a caption (scenario, runs, simulated time, speed); a run of a "
        "compare pair is drawn with its partner.",
    )
    add_video(
        "webm",
        "The run as a WebM video (VP9)",
        "The same frames as the MP4, as WebM (VP9): for browsers and sites that prefer it.",
    )
    add_video(
        "gif",
        "The run as an animated GIF",
        "The same frames as the MP4, as a GIF (larger: for places that take no video).",
    )

    @router.get(
        "/{run_id}/replay.html",
        response_class=FileResponse,
        responses={200: {"content": {"text/html": {}}}, **_REFUSALS},
        summary="A standalone 3D replay of the run: one HTML file that plays offline",
    )
    async def replay_page(
        request: Request,
        run_id: RunId,
        fps: Annotated[
            float | None, Query(description="frames per simulated second, 1 .. 30 (default 10)")
        ] = None,
    ) -> FileResponse:
        """The dashboard's 3D scene (vehicle, reference, funnel region, trail) recorded with
        viser's scene serializer, with play, pause and a time slider; save it and open it
        from disk, no server or network needed."""
        only_query(request, {"fps"})
        rate = bounded("replay_fps", replay.DEFAULT_FPS if fps is None else fps, ("query", "fps"))
        path = await sharing.running().replay(run_id, rate)
        return _file(path, "text/html; charset=utf-8", f"run-{run_id}-replay.html")

    @router.get(
        "/{run_id}/report.html",
        response_class=FileResponse,
        responses={200: {"content": {"text/html": {}}}, **_REFUSALS},
        summary="A one-page summary of the run, printable",
    )
    async def report_page(request: Request, run_id: RunId) -> FileResponse:
        """Scenario and its differences from its preset, how the run ended (in plain words
        and technically), metrics, event log, funnel and input plots (embedded PNG)."""
        only_query(request, set())
        path = await sharing.running().report(run_id)
        return _file(path, "text/html; charset=utf-8", f"run-{run_id}-report.html")

    return router
