"""Renders run in processes of their own, never on the server's threads.

Drawing a frame is Python (matplotlib) from start to end: on a thread of the server it would
hold the GIL and starve the event loop for as long as it draws. So each render is one child
process, started from the run workers' context (:func:`server.pool.worker_context`: the
forkserver on Linux), given the runs to draw (pickled over its pipe) and the path to write,
and waited for on a thread that only blocks on the pipe (it holds no GIL meanwhile).

The jobs (:func:`video_job`, :func:`replay_job`, :func:`report_job`) are module-level
functions, so a child can be handed them by name. A job writes its file whole and renames it
into place; a child that dies (killed, out of memory) leaves no file, and the render is a
:class:`RenderFailed`. :meth:`RenderProcesses.close` (the server stopping) kills the children
still drawing.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from server.pool import worker_context
from web.share.source import Shared, VideoOptions

log = logging.getLogger("auv_ppc.share")

#: s a child is given to exit once killed, before the server stops waiting for it
KILL_WAIT_S = 5.0


class RenderFailed(Exception):
    """A render's process failed or died; its sentence says how."""


def write_whole(path: Path, text: str) -> None:
    """``text`` into ``path`` whole, then renamed into place (never half a file)."""
    part = path.with_name(path.name + f".part{os.getpid()}-{threading.get_ident()}")
    try:
        part.write_text(text, encoding="utf-8")
        part.replace(path)
    finally:
        part.unlink(missing_ok=True)


def video_job(shared: Shared, path: Path, options: VideoOptions) -> None:
    from web.share.video import render_video

    render_video(shared, options, path)


def replay_job(shared: Shared, path: Path, fps: float) -> None:
    from web.share.replay_html import replay_html

    write_whole(path, replay_html(shared, fps))


def report_job(shared: Shared, path: Path) -> None:
    from web.share.report import report_html

    write_whole(path, report_html(shared))


Job = Callable[..., None]


def _child(conn: Connection, job: Job, shared: Shared, path: Path, args: tuple[Any, ...]) -> None:
    """The render process: do the job, say how it went, exit."""
    try:
        job(shared, path, *args)
    except BaseException as exc:  # noqa: BLE001 - every failure is the parent's to report
        conn.send(("failed", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
    else:
        conn.send(("done", "", ""))
    finally:
        conn.close()


def _wait(conn: Connection, process: BaseProcess) -> tuple[str, str, str]:
    """On a waiting thread: the child's word, or how it died."""
    try:
        message: tuple[str, str, str] = conn.recv()
    except (EOFError, OSError):
        process.join(KILL_WAIT_S)
        return ("died", f"its process ended with exit code {process.exitcode} before it had drawn", "")
    finally:
        conn.close()
    process.join(KILL_WAIT_S)
    return message


class RenderProcesses:
    """At most ``size`` render processes at once (the caller's slots hold the limit)."""

    def __init__(self, size: int):
        self.context = worker_context()
        self.waiters = ThreadPoolExecutor(max(1, size), thread_name_prefix="auv-ppc-render-wait")
        self.children: set[BaseProcess] = set()  # changed on the event loop only
        self.closed = False

    async def run(self, job: Job, shared: Shared, path: Path, *args: Any) -> None:
        """``job(shared, path, *args)`` in a new process; RenderFailed if it fails or dies."""
        if self.closed:
            raise RenderFailed("the server is stopping")
        parent, child = self.context.Pipe(duplex=False)
        process = self.context.Process(
            target=_child, args=(child, job, shared, path, args), name="auv-ppc-render", daemon=True
        )
        process.start()
        child.close()
        self.children.add(process)
        try:
            loop = asyncio.get_running_loop()
            outcome, said, trace = await loop.run_in_executor(self.waiters, _wait, parent, process)
        finally:
            self.children.discard(process)
        if outcome != "done":
            if trace:
                log.warning("a render failed (%s): %s", job.__name__, trace)
            raise RenderFailed(f"drawing failed: {said}")

    def close(self) -> None:
        """The server stops: kill the children still drawing (their files are not kept)."""
        self.closed = True
        for process in list(self.children):
            process.kill()
        self.waiters.shutdown(wait=False, cancel_futures=True)
