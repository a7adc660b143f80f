"""What a live run costs a worker, where a new run goes, and how long a queued one waits.

A run's cost is the CPU seconds its worker spends per simulated second (its chunks, frames
and storage: :class:`server.messages.Load`). A paced run at speed s commits ``s x cost``
cores (at most one: a run is computed on one core); a "max" run or a paused one commits
nothing, since paced runs come first in a worker and "max" runs share what they leave. A
run sped up past the speed it was admitted at keeps the commit it was admitted with
(:func:`held_speed`): its speed-up is served from what is left, as a "max" run is.
Until a run has done its first chunk its cost is the one last measured for runs of the same
scenario (name, law and integrator), or :data:`DEFAULT_COST_S` for a scenario not seen yet.

Pure functions over counts and costs, so the policy is tested without processes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim_core.scenario import Scenario

#: the cost assumed for a scenario no run has measured yet, CPU s per simulated s: about 14x
#: a demo preset's (1.4 ms) and a quarter of the 500 s paper runs' (84 ms), and corrected by
#: the run's own first chunk, milliseconds after it starts
DEFAULT_COST_S = 0.02
#: weight of a new measurement in a scenario's remembered cost
LEARN_RATE = 0.5
#: what a paced run costs its worker beyond its own chunks, CPU s per simulated s: the
#: worker's loop looking at it and waking for it (50 demo runs at 2x on one worker: 0.45
#: cores used against 0.30 in the runs' own costs, /tmp bench of server.worker.Host)
LOOP_COST_S = 0.0015


class CostBook:
    """The cost last measured for each kind of scenario (name, law, integrator)."""

    def __init__(self) -> None:
        self._costs: dict[tuple[str, str, str], float] = {}

    @staticmethod
    def key(sc: Scenario) -> tuple[str, str, str]:
        return sc.name, sc.controller.law, sc.integrator.method

    def estimate(self, sc: Scenario) -> float:
        return self._costs.get(self.key(sc), DEFAULT_COST_S)

    def learn(self, sc: Scenario, cost: float) -> None:
        if not math.isfinite(cost) or cost <= 0:
            return
        key = self.key(sc)
        old = self._costs.get(key)
        self._costs[key] = cost if old is None else old + LEARN_RATE * (cost - old)


def need(speed: float | str, cost: float, paused: bool = False) -> float:
    """Cores a run commits: speed x (cost + the loop's share) for a paced run, at most 1;
    0 when "max" or paused."""
    if paused or speed == "max":
        return 0.0
    return min(1.0, float(speed) * (cost + LOOP_COST_S))


def held_speed(speed: float | str, admitted: float | str) -> float | str:
    """The speed whose CPU a live run keeps committed: its speed, or the speed it was
    admitted at if it has sped up since ("max" commits nothing). A speed-up plays on what
    the worker has to spare, like a "max" run: it never queues someone else's new run. In a
    room of demo runs, each starting at 2x and going to 10x once its funnels have closed, the
    speed-ups committed 1.6 cores and every new run waited in line, up to 40 s; now the new
    run starts, and where the cores do run short every paced run falls behind a little and
    says so ("playing at 6x of 10x: the server is busy")."""
    if speed == "max" or admitted == "max":
        return "max"
    return min(float(speed), float(admitted))


@dataclass
class SlotLoad:
    """One ready worker as placement sees it."""

    index: int
    committed: float  # cores its paced live runs commit
    hosted: int  # runs it holds


def choose(slots: Sequence[SlotLoad], wanted: float, limit: float, per_worker: int) -> int | None:
    """The worker for a run that commits ``wanted`` cores: the least committed one with room
    (fewest runs on a tie), or None when every worker is full. A run that alone needs more
    than ``limit`` goes on a worker that commits nothing (it plays slower than asked there)."""
    best: SlotLoad | None = None
    for s in slots:
        if s.hosted >= per_worker:
            continue
        fits = s.committed + wanted <= limit + 1e-12 or (s.committed == 0 and wanted > limit)
        if not fits:
            continue
        if best is None or (s.committed, s.hosted) < (best.committed, best.hosted):
            best = s
    return None if best is None else best.index


@dataclass
class Ending:
    """A live run's end as the queue estimate sees it."""

    slot: int
    committed: float
    remaining_s: float | None  # wall seconds to its end at its speed (None: not known)


def queue_waits(
    slots: Sequence[SlotLoad],
    endings: Sequence[Ending],
    wanted: Sequence[float],
    limit: float,
    per_worker: int,
) -> list[float | None]:
    """Seconds until each queued run (needing ``wanted[i]`` cores, in queue order) starts,
    if the live runs end when their speeds say and the queue is served in order; None from
    the first that waits for a run whose end is not known."""
    loads = {s.index: SlotLoad(s.index, s.committed, s.hosted) for s in slots}
    known = sorted((e for e in endings if e.remaining_s is not None), key=lambda e: e.remaining_s or 0.0)
    now = 0.0
    k = 0
    out: list[float | None] = []
    for w in wanted:
        while True:
            index = choose(list(loads.values()), w, limit, per_worker)
            if index is not None:
                loads[index].committed += w
                loads[index].hosted += 1
                out.append(now)
                break
            if k >= len(known):  # nothing known ends: the rest wait for what is not known
                return out + [None] * (len(wanted) - len(out))
            e = known[k]
            k += 1
            now = max(now, e.remaining_s or 0.0)
            if e.slot in loads:
                loads[e.slot].committed = max(0.0, loads[e.slot].committed - e.committed)
                loads[e.slot].hosted = max(0, loads[e.slot].hosted - 1)
    return out
