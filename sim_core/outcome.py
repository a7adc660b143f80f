"""Why a run ended, as a machine-readable value beside the human sentence.

The simulation itself ends a run with one of the first six causes; the service that runs it
adds the others (a run it stopped, or lost). Programs decide from these values, never from
the sentence, which is for people and may be reworded.
"""

from __future__ import annotations

from enum import StrEnum


class EndCause(StrEnum):
    """The cause of a run's end (the value of ``end_cause`` in every run's JSON)."""

    # --- set by the simulation (sim_core) -------------------------------------------------
    COMPLETED = "completed"  # reached its duration
    FUNNEL_EXIT = "funnel_exit"  # an error reached (or started outside) its funnel bound
    SWAY_MISMATCH = "sway_mismatch"  # |X_d2 - v| reached K2: zbar2_2 can no longer be zeroed
    NON_FINITE = "non_finite"  # the state became NaN or infinite
    STEP_UNDERFLOW = "step_underflow"  # the step size fell below h_min (too stiff to follow)
    STEP_BUDGET = "step_budget"  # the integrator used up its step budget
    # --- set by the run service (server) --------------------------------------------------
    CANCELLED = "cancelled"  # stopped by a client
    PAUSED_TIMEOUT = "paused_timeout"  # paused for longer than the server's pause_timeout_s
    WORKER_DIED = "worker_died"  # the worker process running it died
    INTERRUPTED = "interrupted"  # the server stopped while it was live
    ERROR = "error"  # an unexpected error inside the worker (a bug, with its message)
    CHUNK_BUDGET = "chunk_budget"  # one chunk needed more than the server's chunk_budget_s

    @property
    def diverged(self) -> bool:
        """A numerical end short of the duration (the simulation's ``diverged`` status)."""
        return self in _DIVERGED


_DIVERGED = frozenset(
    {
        EndCause.FUNNEL_EXIT,
        EndCause.SWAY_MISMATCH,
        EndCause.NON_FINITE,
        EndCause.STEP_UNDERFLOW,
        EndCause.STEP_BUDGET,
    }
)
