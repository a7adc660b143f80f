"""One worker's Host, in this process: many runs interleaved on one pipe, each with the rows
it has alone, a run that raises or needs too much ending only itself, and earliest deadline
first among paced runs."""

from __future__ import annotations

import multiprocessing
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from server import worker
from server.messages import (
    Applied,
    Chunk,
    ControlRun,
    Ended,
    Exit,
    Frames,
    FromWorker,
    Load,
    StartRun,
    StopRun,
)
from sim_core.outcome import EndCause
from sim_core.presets import load_preset
from sim_core.simulate import Simulation

pytestmark = pytest.mark.timeout(120)


class HostThread:
    """A Host serving one end of a pipe on a thread; what it sends, sorted by run."""

    def __init__(self) -> None:
        self.ours, theirs = multiprocessing.Pipe(duplex=True)
        self.host = worker.Host(theirs)
        self.inbox: queue.Queue[FromWorker] = queue.Queue()
        self.thread = threading.Thread(target=self.host.serve, daemon=True)
        self.reader = threading.Thread(target=self._read, daemon=True)

    def __enter__(self) -> HostThread:
        self.reader.start()  # first: a Host blocks on a full pipe nobody reads
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.ours.send(Exit())
        self.thread.join(30)

    def _read(self) -> None:
        while True:
            try:
                self.inbox.put(self.ours.recv())
            except (EOFError, OSError):
                return

    def send(self, msg: Any) -> None:
        self.ours.send(msg)

    def messages(self, until_ended: set[str], timeout: float = 90.0) -> Iterator[FromWorker]:
        """Every message until each run of ``until_ended`` has ended."""
        left = set(until_ended)
        deadline = time.monotonic() + timeout
        while left:
            msg = self.inbox.get(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(msg, Ended):
                left.discard(msg.run_id)
            yield msg


def start(run_id: str, preset: str = "demo-sinusoid", speed: float | str = "max", **over: Any) -> StartRun:
    sc = load_preset(preset).model_copy(update=over)
    return StartRun(run_id, sc.model_dump_json(), speed, 30.0, False)  # type: ignore[arg-type]


def stored_rows(msgs: list[FromWorker], run_id: str) -> np.ndarray:
    chunks = sorted(
        (m for m in msgs if isinstance(m, Chunk) and m.run_id == run_id), key=lambda m: m.row_start
    )
    start = 0
    for c in chunks:  # contiguous, in order
        assert c.row_start == start
        start += len(c.rows)
    return np.concatenate([c.rows for c in chunks])


def alone(preset: str, duration: float) -> np.ndarray:
    """The rows a Simulation gives in the worker's chunks, with nobody else around."""
    sim = Simulation(load_preset(preset).model_copy(update={"duration": duration}))
    while not sim.done:
        sim.advance(1.0 / 30.0)
    return sim.table()[:, 1:].astype(np.float32)


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    worker.warm_up()


def test_runs_interleaved_on_one_worker_store_the_rows_each_has_alone():
    presets = ["demo-sinusoid", "demo-circle", "demo-figure-eight", "paper-case-1-com"]
    with HostThread() as h:
        for k, p in enumerate(presets):
            h.send(start(f"max{k}", p, duration=6.0))
        for k, p in enumerate(presets[:2]):  # paced ones beside them
            h.send(start(f"paced{k}", p, speed=20.0, duration=3.0))
        ids = {f"max{k}" for k in range(4)} | {"paced0", "paced1"}
        msgs = list(h.messages(ids))
    ends = {m.run_id: m for m in msgs if isinstance(m, Ended)}
    assert all(ends[i].status == "finished" for i in ids)
    for k, p in enumerate(presets):
        assert np.array_equal(stored_rows(msgs, f"max{k}"), alone(p, 6.0), equal_nan=True)
    for k, p in enumerate(presets[:2]):
        assert np.array_equal(stored_rows(msgs, f"paced{k}"), alone(p, 3.0), equal_nan=True)
    # every run's first chunk was costed (admission reads it), and later reports go on
    costs = [m.costs for m in msgs if isinstance(m, Load)]
    assert any(set(c) >= {"max0", "paced0"} for c in costs)


def test_a_run_that_raises_ends_only_itself(monkeypatch):
    real = Simulation.advance

    def advance(self: Simulation, seconds: float, max_steps: int | None = None) -> tuple[int, int]:
        if self.scenario.name == "boom" and self.t > 0.5:
            raise SystemExit("a run that tries to stop its worker")
        return real(self, seconds, max_steps)

    monkeypatch.setattr(Simulation, "advance", advance)
    with HostThread() as h:
        h.send(start("bad", name="boom", duration=5.0))
        h.send(start("good", duration=5.0))
        msgs = list(h.messages({"bad", "good"}))
        ends = {m.run_id: m for m in msgs if isinstance(m, Ended)}
        assert (ends["bad"].status, ends["bad"].end_cause) == ("failed", EndCause.ERROR)
        assert "SystemExit: a run that tries to stop its worker" in (ends["bad"].reason or "")
        assert ends["good"].status == "finished"
        # the host goes on serving new runs
        h.send(start("after", duration=1.0))
        after = [m for m in h.messages({"after"}) if isinstance(m, Ended)]
    assert after[-1].status == "finished"


def test_a_run_whose_chunk_needs_too_many_steps_ends_and_the_paced_run_beside_it_stays_on_time():
    # rk4 at 1e-9 s: 3.3e7 steps a chunk, far beyond the budget (2 s / 10 us = 200,000 steps)
    absurd = load_preset("demo-sinusoid").model_copy(update={"duration": 5.0})
    absurd = absurd.model_copy(
        update={"integrator": absurd.integrator.model_copy(update={"method": "rk4", "h0": 1e-9})}
    )
    with HostThread() as h:
        h.send(start("paced", speed=2.0, duration=4.0))
        h.send(StartRun("absurd", absurd.model_dump_json(), "max", 30.0, False, chunk_budget_s=2.0))
        msgs = list(h.messages({"absurd", "paced"}))
    ends = {m.run_id: m for m in msgs if isinstance(m, Ended)}
    assert (ends["absurd"].status, ends["absurd"].end_cause) == ("failed", EndCause.CHUNK_BUDGET)
    assert "chunk budget" in (ends["absurd"].reason or "")
    assert ends["absurd"].t_end < 1.0 / 30.0  # its first chunk was its last
    assert ends["paced"].status == "finished"
    # the paced run kept its clock: never ahead of it (4 s at 2x take at least 2 s of wall)
    frames = [m for m in msgs if isinstance(m, Frames) and m.run_id == "paced"]
    assert frames[-1].produced - frames[0].produced >= 2.0 - 1.0 / 30.0


def test_controls_land_at_a_chunk_boundary_between_the_others_chunks():
    with HostThread() as h:
        h.send(start("other", speed="max", duration=20.0))
        h.send(
            StartRun(
                "ctl",
                load_preset("demo-sinusoid").model_copy(update={"duration": 2.0}).model_dump_json(),
                1.0,
                30.0,
                True,
            )
        )
        h.send(ControlRun("ctl", 1, "set_gains", {"K2": 500.0}))
        h.send(ControlRun("ctl", 2, "speed", "max"))
        h.send(ControlRun("ctl", 3, "resume", None))
        msgs = list(h.messages({"ctl", "other"}))
    applied = [m.event for m in msgs if isinstance(m, Applied) and m.run_id == "ctl"]
    assert [e["type"] for e in applied] == ["set_gains", "speed", "resume"]
    assert all(e["t"] == 0.0 for e in applied)  # started paused: all at the first boundary
    # the same rows as the gain change made alone at t = 0
    sim = Simulation(load_preset("demo-sinusoid").model_copy(update={"duration": 2.0}))
    sim.set_gains(K2=500.0)
    while not sim.done:
        sim.advance(1.0 / 30.0)
    assert np.array_equal(stored_rows(msgs, "ctl"), sim.table()[:, 1:].astype(np.float32), equal_nan=True)


def test_many_paced_runs_on_one_host_all_finish_and_none_runs_ahead_of_its_clock():
    """40 paced runs at 4x on one Host: each one's frames are released no sooner than its
    clock says (how close to on time they are is the bench's figure, not a test's)."""
    n, speed = 40, 4.0
    with HostThread() as h:
        for k in range(n):
            h.send(start(f"p{k}", speed=speed, duration=8.0))
        first: dict[str, tuple[float, float]] = {}
        last: dict[str, tuple[float, float]] = {}
        for m in h.messages({f"p{k}" for k in range(n)}):
            if isinstance(m, Frames):
                first.setdefault(m.run_id, (m.produced, m.t_sim))
                last[m.run_id] = (m.produced, m.t_sim)
    assert len(first) == n and all(last[r][1] == 8.0 for r in first)
    # frames are due at t / speed after the run's start; a frame is never released early
    # (the tolerance: the first frame, row 0, is released at once, a few ms before the clock
    # is anchored, and time.time() against time.monotonic() may step by a millisecond)
    rates = [(last[r][1] - first[r][1]) / (last[r][0] - first[r][0]) for r in first]
    assert max(rates) <= speed * 1.01, max(rates)


def test_a_paced_run_the_worker_cannot_keep_up_with_says_busy_in_its_frames():
    # the 500 s paper run costs about 84 ms of CPU per simulated second: at 1000x it would
    # need some 84 cores, so on any machine it falls behind its clock and re-anchors
    with HostThread() as h:
        h.send(start("fast", "paper-case-1-k2000", speed=1000.0, duration=500.0))
        busy = False
        for m in h.messages({"fast"}):
            if isinstance(m, Frames) and m.busy:
                busy = True
                h.send(StopRun("fast", "cancel"))
    assert busy
