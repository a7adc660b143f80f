"""What the benches share: a real server on a free loopback port, and the figures of this
machine's processes (read from /proc: the benches run on Linux, as the image does).

Memory is in MiB: :func:`rss_mib` the resident set of one process, :func:`pss_mib` its
proportional set (pages shared with other processes, such as the compiled code a forkserver
and the workers forked from it share, counted once in a sum). :func:`family` lists a process
and its descendants, so a figure of a server or a study can be summed over its workers.

:class:`HealthProbe` times ``/api/health`` from a process of its own while a bench loads the
server. A probe in a thread of the bench times the bench as much as the server: the thread
needs the GIL between every step of its request, and a bench thread that builds a 120 KB
body or reads 64 answers at once holds it for milliseconds at a time. Each answer is stamped
with ``time.perf_counter()`` when it was asked: on Linux that is ``CLOCK_MONOTONIC``, one
clock for every process, so the bench cuts the answers into its phases by the times it
started them (:attr:`HealthProbe.phase`).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from multiprocessing.synchronize import Event
from pathlib import Path
from typing import Any

import httpx

#: every request's content type: state changes need it (server.security)
JSON = {"content-type": "application/json"}

CLK = os.sysconf("SC_CLK_TCK")  # clock ticks a second, of /proc/PID/stat's CPU times
PAGE = os.sysconf("SC_PAGE_SIZE")  # bytes, of /proc/PID/statm's page counts


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the kernel's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@contextlib.contextmanager
def running_server(
    env: dict[str, str] | None = None, ready_timeout: float = 180.0
) -> Iterator[tuple[str, subprocess.Popen[bytes], float]]:
    """``python -m auv_ppc serve`` on a free loopback port with a temporary data directory and
    ``AUV_PPC_*`` settings from ``env``; yields ``(base_url, process, seconds to a warm
    pool)`` once every worker is ready, and stops it after. Raises RuntimeError (with the
    server's log) if it exits or is not ready in time."""
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="auv-ppc-bench-") as tmp:
        log_path = Path(tmp) / "server.log"
        log = open(log_path, "wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "auv_ppc", "serve", "--port", str(port), "--data-dir", f"{tmp}/data"],
            env=dict(os.environ, AUV_PPC_LOG_LEVEL="warning", **(env or {})),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            t_start = time.perf_counter()
            while True:
                if proc.poll() is not None:
                    log.flush()
                    raise RuntimeError(log_path.read_text()[-3000:])
                try:
                    h = httpx.get(f"{base}/api/health", timeout=2).json()
                    if h["workers"]["ready"] == h["workers"]["size"]:
                        break
                except httpx.TransportError:
                    pass
                if time.perf_counter() > t_start + ready_timeout:
                    raise RuntimeError(f"the server did not get ready in {ready_timeout:g} s")
                time.sleep(0.1)
            yield base, proc, time.perf_counter() - t_start
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()


def parent(pid: int) -> int | None:
    """The parent of ``pid`` (None if it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])  # "pid (comm) state ppid ...": comm may hold spaces


def family(pid: int) -> list[int]:
    """``pid`` and all its descendants (a server's forkserver and the workers it forked, a
    study's pool), ``pid`` first."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            up = parent(int(d.name))
            if up is not None:
                children.setdefault(up, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def cpu_s(pid: int) -> float | None:
    """CPU time (user + system) of one process so far, s; None once it is gone."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / CLK  # utime + stime


def rss_mib(pid: int) -> float:
    """Resident set size of one process, MiB (0 once it is gone)."""
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 2**20
    except OSError:
        return 0.0


def pss_mib(pid: int) -> float:
    """Proportional set size of one process, MiB; its resident size where the kernel gives
    no smaps_rollup (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return rss_mib(pid)


def tree_rss_mib(pid: int) -> float:
    """Resident set size of ``pid`` and all its descendants, MiB."""
    return sum(rss_mib(p) for p in family(pid))


def tree_cpu_s(pid: int) -> dict[int, float]:
    """CPU time (user + system) of ``pid`` and of each descendant alive now, s, by pid."""
    times = {p: cpu_s(p) for p in family(pid)}
    return {p: c for p, c in times.items() if c is not None}


def load_average() -> str:
    """The machine's load average over 1, 5 and 15 minutes, as a phrase (a shared machine's
    figures are read beside it)."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0-100) of ``values``, nearest rank (nan for none)."""
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


#: seconds between an answer and the next request
PROBE_EVERY_S = 0.05


def _ask(base: str, every_s: float, local_address: str | None, stop: Event, out: Any) -> None:
    """The probe process: GET /api/health every ``every_s`` until ``stop``; each request as
    ``(asked at, seconds to the answer or None if it failed)`` on ``out``."""
    transport = httpx.HTTPTransport(local_address=local_address) if local_address else None
    with httpx.Client(base_url=base, timeout=30, transport=transport) as http:
        while not stop.is_set():
            asked = time.perf_counter()
            took: float | None
            try:
                http.get("/api/health").raise_for_status()
                took = time.perf_counter() - asked
            except httpx.HTTPError:
                took = None
            out.put((asked, took))
            stop.wait(every_s)


@dataclass
class HealthProbe:
    """``with HealthProbe(base) as probe:`` asks the server's health from another process
    while the block runs. Set :attr:`phase` as the bench moves on; :meth:`times` and
    :meth:`line` give the answers asked during a phase. ``local_address`` is the address the
    probe connects from (another client than the bench's, for the per-address limits)."""

    base: str
    every_s: float = PROBE_EVERY_S
    local_address: str | None = None
    _marks: list[tuple[float, str]] = field(default_factory=lambda: [(0.0, "start")])
    _answers: list[tuple[float, float | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        ctx = mp.get_context("spawn")  # not a fork of a bench with threads and an event loop
        self._stop = ctx.Event()
        self._out = ctx.Queue()
        self._proc = ctx.Process(
            target=_ask,
            args=(self.base, self.every_s, self.local_address, self._stop, self._out),
            daemon=True,
        )

    def __enter__(self) -> HealthProbe:
        self._proc.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._drain()
        self._proc.join(35)
        if self._proc.is_alive():
            self._proc.kill()
        self._drain()

    @property
    def phase(self) -> str:
        return self._marks[-1][1]

    @phase.setter
    def phase(self, name: str) -> None:
        self._marks.append((time.perf_counter(), name))

    def _drain(self) -> None:
        while True:
            try:
                self._answers.append(self._out.get_nowait())
            except queue.Empty:
                return

    def _phase_at(self, t: float) -> str:
        name = self._marks[0][1]
        for start, n in self._marks:
            if start > t:
                break
            name = n
        return name

    def times(self, phase: str) -> tuple[list[float], int]:
        """The response times (s) of the requests asked during ``phase``, and how many of
        its requests failed."""
        self._drain()
        ok, failed = [], 0
        for asked, took in self._answers:
            if self._phase_at(asked) == phase:
                if took is None:
                    failed += 1
                else:
                    ok.append(took)
        return ok, failed

    def line(self, phase: str) -> str:
        t, fails = self.times(phase)
        return (
            f"  /api/health during {phase}: {len(t)} answers, p50 {percentile(t, 50) * 1e3:.1f} ms, "
            f"p99 {percentile(t, 99) * 1e3:.1f} ms, max {max(t, default=float('nan')) * 1e3:.1f} ms"
            + (f", {fails} failed" if fails else "")
        )
