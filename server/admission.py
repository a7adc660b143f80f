"""Admission and limits: what the service accepts, checked before anything is queued.

Every refusal names the field and the limit (``InvalidInput``, a 422) or says what is full
(``LimitExceeded``, a 429; ``StorageFull``, a 507). Pure checks over the settings and the
counts they are given.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from pydantic import ValidationError

from server.exceptions import InvalidInput, LimitExceeded, StorageFull
from server.model import MIN_FRAME_RATE, RunOptions
from server.quotas import who
from server.settings import Settings
from sim_core.errors import describe
from sim_core.scenario import Gains, Scenario

Loc = tuple[int | str, ...]


class Admission:
    def __init__(self, settings: Settings):
        self.settings = settings
        #: the study store's pages in use, bytes: they count in the storage quota too (the
        #: app sets it from its study service; none without one)
        self.study_bytes: Callable[[], int] = lambda: 0

    def options(self, options: RunOptions, loc: Loc = ("body",)) -> tuple[float | Literal["max"], float]:
        """The speed and frame rate a run streams at, within the server's limits."""
        s = self.settings
        errors = []
        if options.speed != "max" and options.speed > s.max_speed:
            errors.append(
                (loc + ("speed",), f'must be at most {s.max_speed:g} (the server\'s max_speed) or "max"')
            )
        rate = options.frame_rate if options.frame_rate is not None else s.frame_rate
        if rate > s.max_frame_rate:
            errors.append(
                (
                    loc + ("frame_rate",),
                    f"must be at most {s.max_frame_rate:g} Hz (the server's max_frame_rate): "
                    f"{MIN_FRAME_RATE:g} .. {s.max_frame_rate:g} Hz",
                )
            )
        if errors:
            raise InvalidInput(errors)
        return options.speed, rate

    def scenario(self, sc: Scenario, loc: Loc = ("body",)) -> None:
        rows = sc.duration * sc.record_rate
        limit = self.settings.max_rows_per_run
        if rows > limit:
            why = (
                f"duration x record_rate = {sc.duration:g} s x {sc.record_rate:g} Hz = {rows:.0f} "
                f"rows; this server records at most {limit} rows per run "
                "(shorten the run or lower record_rate)"
            )
            raise InvalidInput([(loc + ("duration",), why)])

    def capacity(self, wanted: int, *, startable: int, queued: int, running: int, committed: float) -> None:
        """Room for ``wanted`` more runs, all or none: ``startable`` of them would start now
        (the workers have CPU for them), the rest must fit in the queue."""
        s = self.settings
        free = startable + max(0, s.max_queued_runs - queued)
        if wanted > free:
            cores = s.workers * s.worker_load_limit
            raise LimitExceeded(
                f"the server's workers are busy: {running} live run(s) on {s.workers} worker(s) "
                f"commit {committed:.2f} of the {cores:.2f} cores this server gives runs "
                f"(workers x worker_load_limit), and {queued} run(s) are queued (at most "
                f"{s.max_queued_runs}, max_queued_runs); try again when one ends",
                limit="max_queued_runs",
            )

    def client_runs(self, client: str, wanted: int, live: int) -> None:
        """Room for ``wanted`` more live runs of one client (a group counts its members)."""
        limit = self.settings.max_runs_per_client
        if live + wanted > limit:
            raise LimitExceeded(
                f"{who(client)} has {live} run(s) queued, running or paused and asked for {wanted} "
                f"more; one client may have at most {limit} (max_runs_per_client): cancel one or "
                "try again when one ends",
                limit="max_runs_per_client",
            )

    def storage(self, needed: int, used: int, reserved: int) -> None:
        """Room in the storage quota for runs that will record ``needed`` bytes, with
        ``used`` bytes stored and ``reserved`` still to come from the live runs."""
        quota = self.quota_bytes
        studies = self.study_bytes()
        if used + studies + reserved + needed > quota:
            of_studies = f", the study store {studies / 2**20:.1f} MiB," if studies else ""
            raise StorageFull(
                f"the run database holds {used / 2**20:.1f} MiB{of_studies} and its live runs will add "
                f"up to {reserved / 2**20:.1f} MiB more; {needed / 2**20:.1f} MiB more for this would "
                f"pass the storage quota of {quota / 2**20:g} MiB (max_storage_mb): delete old runs"
                + (" or studies" if studies else "")
            )

    @property
    def quota_bytes(self) -> int:
        return int(self.settings.max_storage_mb * 2**20)

    def event_room(self, run_id: str, recorded: int, pending: int) -> None:
        if recorded + pending >= self.settings.max_events_per_run:
            raise LimitExceeded(
                f"run {run_id} has recorded {recorded} controls, the most this server keeps per run",
                limit="max_events_per_run",
            )

    def speed(self, payload: Any) -> float | Literal["max"]:
        try:
            options = RunOptions(speed=payload)
        except ValidationError as exc:
            raise InvalidInput([(("speed",), line) for line in describe(exc)]) from None
        speed, _ = self.options(options, loc=())
        return speed

    def gains(self, current: Gains, payload: Any) -> tuple[Gains, dict[str, Any]]:
        """The gains in force after a change, and the change as JSON (tuples as lists)."""
        changes = {k: v for k, v in dict(payload or {}).items() if v is not None}
        if not changes:
            raise InvalidInput([((), "give at least one gain to change")])
        try:
            new = Gains.model_validate({**current.model_dump(), **changes})
        except ValidationError as exc:
            raise InvalidInput([((), line) for line in describe(exc)]) from None
        return new, {k: (list(v) if isinstance(v, tuple) else v) for k, v in changes.items()}

    def clients(self, run_id: str, watching: int) -> None:
        if watching >= self.settings.max_clients_per_run:
            raise LimitExceeded(
                f"run {run_id} already has {self.settings.max_clients_per_run} "
                "clients (watching or replaying), the most this server allows (max_clients_per_run)",
                limit="max_clients_per_run",
            )
