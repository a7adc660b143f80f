"""The study workers' turns, shared fairly among clients, and each client's budget of them.

Every live study has an engine of its own (its processes, stopped with it), and every tune
a pool of its own, but only ``study_workers`` batches of samples (or a tune's scenarios, one
a turn) compute at once across all of them: each goes only in its turn
(:class:`studies.engines.Gate`; ``studies.tune.tune(gate=...)``). A free turn goes to the
client that holds the fewest turns among those waiting for one, and between equals to the
one served longest ago: with one worker, two clients' studies take a batch each in turn
(each at about half speed, where one study alone has the whole worker), and a long study no
longer holds the only place while every other client is refused.

A turn's wall time is its worker's time (a worker computes its batch flat out), charged to
the client: ``study_cpu_budget_s`` of it in any :data:`BUDGET_WINDOW_S`. A client over its
budget gets no more turns (its running study ends ``interrupted``, its samples kept and
resumable, saying so, and so does its running tune, its trials so far kept) and no new study
or tune until enough of the window has passed.

A study on a Dask cluster (``dask_scheduler``) asks no turn: the cluster's workers are its
own, and the engine keeps only a few tasks a worker in flight, so two studies there share it
as they refill. Its tasks' compute time (their samples' ``wall_s``) is charged to the same
budget, checked before each task (:class:`studies.engines.Meter`).

Thread-safe: the jobs' threads ask for turns, the pools' callback threads give them back,
the event loop reads the budgets.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

from studies.engines import EngineStopped

#: the window a client's budget of study-worker time counts over, seconds (a rolling day)
BUDGET_WINDOW_S = 86_400.0
#: how often a thread waiting for a turn looks again whether its engine was stopped, seconds
POLL_S = 0.2


class BudgetSpent(RuntimeError):
    """A client's study-worker time in the window is at its budget: no more turns."""


class FairShare:
    """The turns of ``slots`` study workers among clients (module docstring)."""

    def __init__(
        self,
        slots: int,
        budget_s: float,
        window_s: float = BUDGET_WINDOW_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.slots = max(1, slots)
        self.budget_s = budget_s
        self.window_s = window_s
        self.clock = clock
        self._cond = threading.Condition(threading.RLock())
        self._held: dict[str, int] = {}  # turns each client holds now
        self._wanting: dict[str, int] = {}  # threads of each client waiting for a turn
        self._served: dict[str, int] = {}  # when each client was last given a turn (a count)
        self._turns = 0
        self._charges: dict[str, deque[tuple[float, float]]] = {}  # (when, seconds) in the window

    def gate(self, client: str | None) -> ClientGate:
        """The :class:`studies.engines.Gate` of one client's study."""
        return ClientGate(self, client or "")

    # --- the budget ---------------------------------------------------------------------

    def spent(self, client: str | None) -> float:
        """The client's study-worker seconds in the window."""
        with self._cond:
            return self._spent(client or "")

    def _spent(self, client: str) -> float:
        charges = self._charges.get(client)
        if not charges:
            return 0.0
        start = self.clock() - self.window_s
        while charges and charges[0][0] < start:
            charges.popleft()
        return sum(s for _, s in charges)

    def retry_after(self, client: str | None) -> float | None:
        """Seconds until the client is under its budget again (None: it is now)."""
        with self._cond:
            key = client or ""
            over = self._spent(key) - self.budget_s
            if over < 0:
                return None
            for when, seconds in self._charges.get(key, ()):
                over -= seconds
                if over < 0:
                    return max(1.0, when + self.window_s - self.clock())
            return self.window_s  # pragma: no cover - the charges sum to what was spent

    def over_budget(self, client: str | None) -> str | None:
        """Why the client may have no more turns (its budget and how soon it frees), or None."""
        wait = self.retry_after(client)
        if wait is None:
            return None
        spent = self.spent(client)
        hours = self.window_s / 3600
        return (
            f"used {spent:,.0f} s of study-worker time in the last {hours:g} h, its budget "
            f"(study_cpu_budget_s = {self.budget_s:g}); more in {wait:,.0f} s"
        )

    # --- turns --------------------------------------------------------------------------

    def _my_turn(self, client: str) -> bool:
        if sum(self._held.values()) >= self.slots:
            return False

        def rank(c: str) -> tuple[int, int]:
            return self._held.get(c, 0), self._served.get(c, -1)

        return all(rank(client) <= rank(other) for other in self._wanting)

    def acquire(self, client: str, wait: bool, stopped: Callable[[], bool]) -> bool:
        with self._cond:
            self._wanting[client] = self._wanting.get(client, 0) + 1
            try:
                while True:
                    if stopped():
                        raise EngineStopped("the engine was terminated")
                    self.check(client)
                    if self._my_turn(client):
                        self._held[client] = self._held.get(client, 0) + 1
                        self._turns += 1
                        self._served[client] = self._turns
                        return True
                    if not wait:
                        return False
                    self._cond.wait(POLL_S)
            finally:
                self._wanting[client] -= 1
                if not self._wanting[client]:
                    del self._wanting[client]

    def _over(self, client: str) -> str:
        why = self.over_budget(client)  # (the condition's lock is re-entrant)
        return f"this client has {why}" if why else "this client is at its study budget"

    def release(self, client: str, held_s: float) -> None:
        with self._cond:
            self._held[client] = max(0, self._held.get(client, 0) - 1)
            if not self._held[client]:
                del self._held[client]
            self.charge(client, held_s)

    def charge(self, client: str, seconds: float) -> None:
        """Charge ``seconds`` of study-worker time to the client (a turn's, or a Dask task's)."""
        with self._cond:
            self._charges.setdefault(client, deque()).append((self.clock(), max(0.0, seconds)))
            self._cond.notify_all()

    def check(self, client: str) -> None:
        """BudgetSpent if the client is at its budget (a study on a Dask cluster, which asks
        no turn, asks this before each task)."""
        with self._cond:
            if self._spent(client) >= self.budget_s:
                raise BudgetSpent(self._over(client))

    def held(self) -> dict[str, int]:
        """The turns each client holds now."""
        with self._cond:
            return dict(self._held)


class ClientGate:
    """One client's :class:`studies.engines.Gate` on a :class:`FairShare`, and its
    :class:`studies.engines.Meter` (for a study on a Dask cluster)."""

    def __init__(self, share: FairShare, client: str) -> None:
        self.share = share
        self.client = client

    def acquire(self, wait: bool, stopped: Callable[[], bool]) -> bool:
        return self.share.acquire(self.client, wait, stopped)

    def release(self, held_s: float) -> None:
        self.share.release(self.client, held_s)

    # a studies.engines.Meter too: a study on a Dask cluster is charged its tasks' time

    def check(self) -> None:
        self.share.check(self.client)

    def charge(self, seconds: float) -> None:
        self.share.charge(self.client, seconds)
