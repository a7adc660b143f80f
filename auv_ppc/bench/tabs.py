"""Benchmark of one dashboard tab without a browser: ``python -m auv_ppc.bench.tabs [--seconds S]``.

A real run service (one worker, a temporary data directory) and a real viser server; the tab
is a ``web.session.Session`` on the service's event loop, built on the viser server's own
GUI and scene (what a ``ClientHandle`` offers, for every client), and a plain websocket
client connected to the viser server receives what a browser would. Printed:

1. click to first frame drawn: from the Session's Run coroutine starting until the tab
   first draws a run's rows, for the tab's first run and a later one, with the steps in
   between (stop the last run, clear the view, draw the reference, start the run, its
   first rows arriving, drawn);
2. frames drawn per second during a demo run;
3. bytes per second sent to the browser during the run (and by message type, decompressed,
   so the heavy ones show).

Figures only, no assertions. Talks only to 127.0.0.1 and stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import viser
import websockets
import zstandard
from websockets.typing import Subprotocol

from server.service import RunService
from server.settings import Settings
from web.app import viser_quiet
from web.session import Session
from web.wording import scenario_label


class _Camera:
    """The camera a tab sets (the bench has no viewport to move)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    look_at: tuple[float, float, float] = (0.0, 0.0, 0.0)


class BenchClient:
    """The part of ``viser.ClientHandle`` a Session uses, on a server's shared GUI and scene."""

    client_id = 0

    def __init__(self, server: viser.ViserServer):
        self.gui, self.scene, self.camera = server.gui, server.scene, _Camera()
        self._server = server

    def atomic(self) -> Any:
        return self._server.atomic()

    def flush(self) -> None:
        self._server.flush()


class Wire:
    """A websocket client of the viser server: what it receives, when, and of which type."""

    def __init__(self) -> None:
        self.log: list[tuple[float, int]] = []  # (monotonic time, bytes on the wire)
        self.by_type: collections.Counter[str] = collections.Counter()
        self.counting = False
        self.arrays = 0  # bytes of raw arrays (viser sends them uncompressed), while counting
        self.total = 0  # bytes on the wire, while counting
        self._zstd = zstandard.ZstdDecompressor()

    async def listen(self, port: int) -> None:
        protocol = Subprotocol(f"viser-v{viser.__version__}")
        async with websockets.connect(
            f"ws://127.0.0.1:{port}/", subprotocols=[protocol], max_size=None
        ) as ws:
            async for msg in ws:
                if not isinstance(msg, bytes):
                    continue
                self.log.append((time.monotonic(), len(msg)))
                if self.counting:
                    self._count(msg)

    def _count(self, msg: bytes) -> None:
        size = int.from_bytes(msg[:8], "little")
        compressed = int.from_bytes(msg[8:16], "little")
        self.total += len(msg)
        self.arrays += len(msg) - 16 - compressed
        inner = self._zstd.decompress(msg[16 : 16 + compressed], max_output_size=size)
        for m in msgspec.msgpack.decode(inner).get("messages", ()):
            self.by_type[str(m.get("type", "?"))] += len(msgspec.msgpack.encode(m))

    def bytes_between(self, t0: float, t1: float) -> int:
        return sum(n for t, n in self.log if t0 <= t < t1)


def _timed(marks: dict[str, float], name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` (a function or a coroutine function) that records when it first returns."""
    if asyncio.iscoroutinefunction(fn):

        async def wrapped_async(*a: Any, **kw: Any) -> Any:
            out = await fn(*a, **kw)
            marks.setdefault(name, time.monotonic())
            return out

        return wrapped_async

    def wrapped(*a: Any, **kw: Any) -> Any:
        out = fn(*a, **kw)
        marks.setdefault(name, time.monotonic())
        return out

    return wrapped


def instrument(session: Session, marks: dict[str, float], draws: list[float]) -> None:
    """Record, for the next run, when each step of the Run coroutine first ends."""
    live, canvas = session.live, session.canvas
    session.runs.start = _timed(marks, "run started (service.create)", session.runs.start)  # type: ignore[method-assign]
    live.follow = _timed(marks, "subscribed", live.follow)  # type: ignore[method-assign]
    canvas.prepare = _timed(marks, "reference drawn", canvas.prepare)  # type: ignore[method-assign]
    canvas.clear = _timed(marks, "view cleared", canvas.clear)  # type: ignore[method-assign]
    live.on_rows = _timed(marks, "first rows arrived", live.on_rows)
    show = canvas.show_state

    def show_state(*a: Any, **kw: Any) -> None:
        show(*a, **kw)
        draws.append(time.monotonic())

    canvas.show_state = show_state  # type: ignore[method-assign]


async def press_run(session: Session) -> None:
    """What the Run button does with the tab's inputs, through the tab's public API: one run
    (the bench's tab is not in compare mode), labelled as Run labels it."""
    if session.ui.compare.value:
        raise SystemExit("the bench times one run a click: compare mode is off in its tab")
    sc = session.scenario_from_inputs()
    await session.play_scenario(sc, scenario_label(sc))


async def press_stop(session: Session) -> None:
    """What the Stop button does: cancel the tab's own runs that have not ended."""
    for track in session.live.owned_live():
        await session.runs.cancel(track.run_id)


async def wait_until(pred: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


async def one_run(session: Session, wire: Wire, seconds: float, label: str) -> None:
    marks: dict[str, float] = {}
    draws: list[float] = []
    instrument(session, marks, draws)
    wire.by_type.clear()
    wire.arrays = wire.total = 0
    wire.counting = True
    t0 = time.monotonic()
    await press_run(session)
    await wait_until(lambda: bool(draws), 60, "the first frame drawn")
    first = draws[0]
    t_end = first + seconds
    await asyncio.sleep(max(0.0, t_end - time.monotonic()))
    wire.counting = False
    n_draws = sum(1 for t in draws if first <= t < t_end)
    sent = wire.bytes_between(first, t_end)
    print(f"\n{label}: click to first frame drawn {1000 * (first - t0):.0f} ms")
    for name, t in sorted(marks.items(), key=lambda kv: kv[1]):
        print(f"  {1000 * (t - t0):7.0f} ms  {name}")
    print(f"  {1000 * (first - t0):7.0f} ms  first frame drawn")
    sim_t = session.live.first.t if session.live.first is not None else float("nan")
    per_frame = sent / max(n_draws, 1) / 1024
    print(
        f"  over the next {seconds:.0f} s (simulated t = {sim_t:.1f} s): {n_draws / seconds:.1f} frames "
        f"drawn/s, {sent / seconds / 1024:.1f} KiB/s sent to the browser ({per_frame:.1f} KiB a frame)"
    )
    total = sum(wire.by_type.values()) or 1
    top = ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in wire.by_type.most_common(4))
    arrays = 100 * wire.arrays / max(wire.total, 1)
    print(
        f"  raw arrays (uPlot data, line points; sent uncompressed): {arrays:.0f}% of the bytes; "
        f"the rest, by message type (decompressed): {top}"
    )
    await press_stop(session)
    await wait_until(lambda: session.live.all_final, 30, "the run to stop")


async def main(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), workers=1, log_level="warning", dashboard=False)
        service = RunService(settings)
        await service.start()
        server: viser.ViserServer | None = None
        listener: asyncio.Task[None] | None = None
        try:
            t = time.monotonic()
            await wait_until(lambda: service.health().workers.ready == 1, 180, "the worker")
            print(f"worker ready in {time.monotonic() - t:.1f} s")
            with viser_quiet():
                server = await asyncio.to_thread(viser.ViserServer, host="127.0.0.1", port=0, verbose=False)
            wire = Wire()
            listener = asyncio.create_task(wire.listen(server.get_port()))
            await wait_until(lambda: bool(server.get_clients()) or bool(wire.log), 30, "the websocket")
            t = time.monotonic()
            session = Session(service, asyncio.get_running_loop(), BenchClient(server), demo=True)  # type: ignore[arg-type]
            print(f"tab built in {1000 * (time.monotonic() - t):.0f} ms")
            await asyncio.sleep(1.0)
            await one_run(session, wire, seconds, "a tab's first run (demo mode)")
            await one_run(session, wire, seconds, "a later run")
            session.close()
        finally:
            if listener is not None:
                listener.cancel()
            if server is not None:
                with viser_quiet():
                    await asyncio.to_thread(server.stop)
            await service.stop()


def cli() -> None:
    p = argparse.ArgumentParser(prog="python -m auv_ppc.bench.tabs", description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=5.0, help="wall seconds measured per run")
    asyncio.run(main(p.parse_args().seconds))


if __name__ == "__main__":
    cli()
