"""What the service and its worker processes say to each other over a pipe: one frozen
dataclass per message, defined here once and used by both sides (:mod:`server.worker` and
:mod:`server.pool` / :mod:`server.lifecycle`). Pickled by ``multiprocessing``; numpy arrays
travel as they are.

service -> worker: :class:`StartRun`, :class:`ControlRun`, :class:`StopRun`, :class:`Exit`
worker -> service: :class:`Ready`, :class:`Frames`, :class:`Chunk`, :class:`Applied`,
:class:`Rejected`, :class:`Ended`, :class:`Load`
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from sim_core.outcome import EndCause

# --- service -> worker ----------------------------------------------------------------------


@dataclass(frozen=True)
class StartRun:
    run_id: str
    scenario_json: str
    speed: float | Literal["max"]
    frame_rate: float  # frames per simulated second
    paused: bool
    #: CPU seconds one chunk may take before the run is ended (``chunk_budget``)
    chunk_budget_s: float = 0.25


@dataclass(frozen=True)
class ControlRun:
    """A control to apply at the next step boundary; answered by Applied or Rejected."""

    run_id: str
    control_id: int
    kind: Literal["set_gains", "pause", "resume", "speed"]
    payload: Any  # set_gains: {gain: value}; speed: a factor or "max"; else None


@dataclass(frozen=True)
class StopRun:
    """End the run now: ``cancel`` (a client asked) or ``shutdown`` (the server stops)."""

    run_id: str
    why: Literal["cancel", "shutdown"]


@dataclass(frozen=True)
class Exit:
    """Leave the process (between runs, or in the middle of one: it ends as interrupted)."""


ToWorker = StartRun | ControlRun | StopRun | Exit

# --- worker -> service ----------------------------------------------------------------------


@dataclass(frozen=True)
class Ready:
    pid: int
    warmup_s: float
    #: the compiled simulation was already in memory when the worker started (it was forked
    #: from the warm forkserver); False when it had to load the cache or compile
    inherited: bool = False


@dataclass(frozen=True)
class Frames:
    """Rows to stream: (n, len(COLUMNS)) float64, decimated to the frame rate."""

    run_id: str
    produced: float  # unix time the worker released them
    t_sim: float
    rows: np.ndarray
    #: the worker could not keep the run's speed lately (it fell behind its clock)
    busy: bool = False


@dataclass(frozen=True)
class Chunk:
    """Recorded rows to store: (n, len(COLUMNS) - 1) float32 (t is implied by the row)."""

    run_id: str
    row_start: int
    rows: np.ndarray
    t_sim: float


@dataclass(frozen=True)
class Applied:
    """A control applied at a step boundary; ``event`` is its entry in the run's log."""

    run_id: str
    control_id: int
    event: dict[str, Any]


@dataclass(frozen=True)
class Rejected:
    run_id: str
    control_id: int
    errors: list[str]


@dataclass(frozen=True)
class Ended:
    """The run's end: ``status`` finished/diverged/cancelled/failed, or ``stopped`` (the
    worker was told to stop for a shutdown: the service records it as interrupted)."""

    run_id: str
    status: Literal["finished", "diverged", "cancelled", "failed", "stopped"]
    end_cause: EndCause | None
    reason: str | None
    t_end: float
    metrics: dict[str, float | None] | None
    stats: dict[str, float]


@dataclass(frozen=True)
class Load:
    """What the worker's runs cost: its process CPU time so far (s), and each live run's CPU
    seconds per simulated second (runs that have done a chunk)."""

    cpu_s: float
    costs: dict[str, float]


FromWorker = Ready | Frames | Chunk | Applied | Rejected | Ended | Load
