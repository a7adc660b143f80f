"""``/api/health`` timed from a process of its own, while a bench loads the server.

A probe in a thread of the bench times the bench as much as the server: the thread needs the
GIL between every step of its request, and a bench thread that builds a 120 KB body or
reads 64 answers at once holds it for milliseconds at a time (Python hands the GIL over every
5 ms). :class:`HealthProbe` asks from a spawned process instead, so what it times is the
server's answer and the machine's CPU, not the bench's own interpreter.

Each answer is stamped with ``time.perf_counter()`` at the moment it was asked. On Linux that
is ``CLOCK_MONOTONIC``, one clock for every process of the machine, so the bench can cut the
answers into its phases by the times it started them (:attr:`HealthProbe.phase`).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import time
from dataclasses import dataclass, field
from multiprocessing.synchronize import Event
from typing import Any

import httpx

from auv_ppc.bench.common import percentile

#: seconds between an answer and the next request
EVERY_S = 0.05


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
    every_s: float = EVERY_S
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
