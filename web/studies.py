"""Every call the dashboard makes into the study service, in one place (``Studies``).

The Studies tab (``web.studies_tab``) never touches ``StudyService`` itself: it starts,
watches, cancels and reads studies and tunes through the ``Studies`` of its browser tab,
as the rest of the tab does runs through ``web.runs.Runs``. What the service asks of a
caller is kept here: the tab's client key (its browser, for the per-client limits) and the
control token of each study or tune it started, which its cancel presents like any other
client's (a tab cancels only what it started).
"""

from __future__ import annotations

import contextlib

from server.exceptions import RunError
from server.studies import (
    Hello,
    JobKind,
    JobSubscription,
    StudyCreated,
    StudyResults,
    StudyService,
    TuneCreated,
)
from sim_core.scenario import Scenario
from studies.spec import Study
from studies.tune import TuneSpec


class Studies:
    """The study service as one browser tab uses it."""

    def __init__(self, service: StudyService, client_key: str | None = None):
        self._service = service
        self._client = client_key
        self._tokens: dict[str, str] = {}  # study or tune id -> control token, of those started here

    async def create_study(self, study: Study) -> StudyCreated:
        created = await self._service.create_study(study, client=self._client)
        self._tokens[created.id] = created.control_token
        return created

    async def create_tune(self, spec: TuneSpec) -> TuneCreated:
        created = await self._service.create_tune(spec, client=self._client)
        self._tokens[created.id] = created.control_token
        return created

    async def subscribe(self, kind: JobKind, job_id: str) -> tuple[Hello, JobSubscription]:
        return await self._service.subscribe(kind, job_id)

    def unsubscribe(self, job_id: str, sub: JobSubscription) -> None:
        self._service.unsubscribe(job_id, sub)

    async def results(self, study_id: str) -> StudyResults:
        return await self._service.results(study_id)

    async def sample_scenario(self, study_id: str, index: int) -> Scenario:
        return await self._service.sample_scenario(study_id, index)

    async def best_scenario(self, tune_id: str) -> Scenario:
        return await self._service.best_scenario(tune_id)

    def running(self) -> list[str]:
        """The ids of the studies and tunes running on the server (this tab's or not)."""
        return self._service.running()

    def is_running(self, kind: JobKind, job_id: str) -> bool:
        return self._service.is_running(kind, job_id)

    async def cancel(self, kind: JobKind, job_id: str) -> None:
        """Cancel a study or tune with this tab's token for it (RunError: Forbidden for one
        this tab did not start, Conflict for one that has ended)."""
        await self._service.authorize(kind, job_id, self._tokens.get(job_id), admin=False)
        await self._service.cancel(kind, job_id)

    async def cancel_quietly(self, kind: JobKind, job_id: str) -> None:
        """:meth:`cancel`, for a tab that is going away: one that has ended (or is not this
        tab's) is left as it is."""
        if self.is_running(kind, job_id):
            with contextlib.suppress(RunError):
                await self.cancel(kind, job_id)
