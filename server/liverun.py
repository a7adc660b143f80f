"""A live run as the service holds it in memory, from its creation until its end is stored.

:class:`LiveRun` is the one record the lifecycle (:mod:`server.lifecycle`) and placement
(:mod:`server.placement`) share; it is read and written on the event loop only.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Literal

from server.model import EndCause, EventView, Progress, QueueView, RunStatus, RunView, run_links, timestamp
from server.pool import WorkerSlot
from sim_core.scenario import Gains, Scenario


@dataclass(eq=False)
class LiveRun:
    id: str
    scenario: Scenario
    scenario_json: str
    scenario_dict: dict[str, Any]
    created: float
    speed: float | Literal["max"]
    admitted_speed: float | Literal["max"]  # the speed it was created with (server.costs.held_speed)
    frame_rate: float
    group: str | None
    paused: bool  # requested (the worker applies it at its next step boundary)
    gains: Gains
    client: str | None = None  # its quota key (server.quotas.client_key); None: in-process
    control_hash: str | None = None  # of its control token (server.tokens)
    label: str | None = None  # a person's own name for it (RunService.rename)
    status: RunStatus = RunStatus.QUEUED
    end_cause: EndCause | None = None
    reason: str | None = None
    started: float | None = None
    finished: float | None = None
    metrics: dict[str, float | None] | None = None
    t: float = 0.0
    rows: int = 0  # recorded rows the storage writer has stored
    ending: bool = False  # its worker ended it; its rows are being stored before the end is told
    events: list[dict[str, Any]] = field(default_factory=list)
    slot: WorkerSlot | None = None
    acks: dict[int, asyncio.Future[dict[str, Any]]] = field(default_factory=dict)
    ended: asyncio.Event = field(default_factory=asyncio.Event)
    end_stored: Future[None] | None = None  # the write of its final record
    pause_timer: asyncio.TimerHandle | None = None  # cancels it after pause_timeout_s paused
    cost: float | None = None  # CPU s per simulated s, as its worker measured it
    queue_info: tuple[int, float | None] | None = None  # while queued: (place, wait s) now
    told_queue: tuple[int, float | None] | None = None  # the place and wait its watchers were told

    @property
    def expected_rows(self) -> int:
        return int(round(self.scenario.duration * self.scenario.record_rate)) + 1

    def view(self, group_members: list[str], clients: int) -> RunView:
        """The run as the API shows it (``group_members``: its group's runs in memory)."""
        sc = self.scenario
        duration = sc.duration
        return RunView(
            id=self.id,
            status=self.status,
            end_cause=self.end_cause,
            reason=self.reason,
            created=timestamp(self.created),
            started=timestamp(self.started),
            finished=timestamp(self.finished),
            name=sc.name,
            label=self.label,
            law=sc.controller.law,
            group=self.group,
            group_members=group_members,
            scenario=self.scenario_dict,
            metrics=self.metrics,
            progress=Progress(
                t=self.t,
                duration=duration,
                fraction=min(1.0, max(0.0, self.t / duration)) if duration else 0.0,
                rows=self.rows,
                speed=self.speed,
                frame_rate=self.frame_rate,
                paused=self.paused if self.status.live else self.status == RunStatus.PAUSED,
                clients=clients,
            ),
            queue=(
                QueueView(position=self.queue_info[0], wait_s=self.queue_info[1])
                if self.status is RunStatus.QUEUED and self.queue_info is not None
                else None
            ),
            events=[EventView.model_validate(e) for e in self.events],
            links=run_links(self.id),
        )
