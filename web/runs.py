"""Every call the dashboard makes into the run service, in one place (``Runs``).

A tab (``web.session.Session``) never touches ``RunService`` itself: it starts, steers,
watches and reads runs through the ``Runs`` of its session. What the service asks of a
caller is kept here: the tab's client key (its browser, for the per-client quotas) and the
control token of each run it started, which its controls present like any other client's
(a tab controls only the runs it started).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.broker import Subscription
from server.model import ControlKind, ControlResult, CreatedRun, RunOptions, RunPage, RunView
from server.service import RunService
from sim_core.scenario import Scenario
from web.fullrun import Window, read_window


class Runs:
    """The run service as one tab uses it."""

    def __init__(self, service: RunService, client_key: str | None = None):
        self._service = service
        self._client = client_key
        self._tokens: dict[str, str] = {}  # run id -> control token, of the runs started here

    async def start(self, scenarios: list[Scenario], options: RunOptions) -> list[CreatedRun]:
        """One run, or (two scenarios, Compare) a group that starts together or not at all."""
        if len(scenarios) == 1:
            runs = [await self._service.create(scenarios[0], options, client=self._client)]
        else:
            runs = await self._service.create_group(scenarios, options, client=self._client)
        self._tokens.update((r.id, r.control_token) for r in runs)
        return runs

    async def control(self, run_id: str, kind: ControlKind, payload: Any = None) -> ControlResult:
        """A control, with the run's token (Forbidden for a run this tab did not start)."""
        await self._service.authorize(run_id, self._tokens.get(run_id))
        return await self._service.control(run_id, kind, payload)

    async def cancel(self, run_id: str) -> None:
        """Stop a run this tab started; one that has already ended (or is unknown, or not
        this tab's) is left as it is."""
        try:
            await self._service.authorize(run_id, self._tokens.get(run_id))
            await self._service.cancel(run_id)
        except Exception:  # already ended
            pass
        self._tokens.pop(run_id, None)

    async def delete(self, run_id: str) -> None:
        """Delete an ended run this tab started (or its user's: the service's ``authorize``);
        NotFound, Forbidden or Conflict (live) as the service raises them."""
        await self._service.authorize(run_id, self._tokens.get(run_id), client=self._client)
        await self._service.delete(run_id)
        self._tokens.pop(run_id, None)

    async def subscribe(self, run_id: str) -> Subscription:
        return await self._service.subscribe(run_id)

    async def series(self, run_id: str, keep: int | None = None) -> tuple[RunView, np.ndarray]:
        return await self._service.series(run_id, keep=keep)

    async def window(self, run_id: str, t0: float, t1: float) -> Window:
        """Rows t0..t1 (s) of a run at its full recorded rate, from storage (web.fullrun)."""
        return await read_window(self._service, run_id, t0, t1)

    async def list_runs(self, offset: int, limit: int) -> RunPage:
        return await self._service.list_runs(offset, limit)

    async def get(self, run_id: str) -> RunView:
        return await self._service.get(run_id)

    async def group(self, group: str) -> list[RunView]:
        return await self._service.group(group)
