"""Every call the dashboard makes into the run service, in one place (``Runs``).

A tab (``web.session.Session``) never touches ``RunService`` itself: it starts, steers,
watches and reads runs through the ``Runs`` of its session. What the service asks of a
caller (a client key today; per-run control tokens later) is kept here, so such a change
lands in this module alone.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.broker import Subscription
from server.model import ControlKind, ControlResult, RunOptions, RunPage, RunView
from server.service import RunService
from sim_core.scenario import Scenario


class Runs:
    """The run service as one tab uses it."""

    def __init__(self, service: RunService):
        self._service = service

    async def start(self, scenarios: list[Scenario], options: RunOptions) -> list[RunView]:
        """One run, or (two scenarios, Compare) a group that starts together or not at all."""
        if len(scenarios) == 1:
            return [await self._service.create(scenarios[0], options)]
        return await self._service.create_group(scenarios, options)

    async def control(self, run_id: str, kind: ControlKind, payload: Any = None) -> ControlResult:
        return await self._service.control(run_id, kind, payload)

    async def cancel(self, run_id: str) -> None:
        """Stop a run; one that has already ended (or is unknown) is left as it is."""
        try:
            await self._service.cancel(run_id)
        except Exception:  # already ended
            pass

    async def subscribe(self, run_id: str) -> Subscription:
        return await self._service.subscribe(run_id)

    async def series(self, run_id: str, keep: int | None = None) -> tuple[RunView, np.ndarray]:
        return await self._service.series(run_id, keep=keep)

    async def list_runs(self, offset: int, limit: int) -> RunPage:
        return await self._service.list_runs(offset, limit)

    async def get(self, run_id: str) -> RunView:
        return await self._service.get(run_id)

    async def group(self, group: str) -> list[RunView]:
        return await self._service.group(group)
