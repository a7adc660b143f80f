"""Benchmark of a room full of tabs: ``python -m auv_ppc.bench.room --tabs N --browsers K --seconds S``.

Starts a real server (``python -m auv_ppc serve`` on a free loopback port, its own temporary
data directory; enough workers and per-client allowance for N runs at once, as every tab
here is the one client 127.0.0.1), then opens N dashboard tabs, each pressing Run on its own
demo run (and pressing it again when that run ends, so every tab runs throughout):

* N - K **protocol tabs**: plain websocket clients of the dashboard's relay (websocket ``/``)
  speaking viser's protocol as the browser does: a camera message first (viser takes a
  client as connected on it), then the click a browser sends on Run (a ``GuiUpdateMessage``
  setting the button's value to true); what the server sends is decoded only as far as
  needed to find the Run button and the "Sim time (s)" box;
* K **browser tabs**: headless chromium pages (Playwright, ``/usr/bin/chromium``,
  1280x800), each in its own browser context (its own cookies: demo mode, as a first
  visit), clicked as a person would.

Once every tab's run has moved (or a deadline passed), S seconds are measured. Printed:
the server process's CPU time over the window per tab (ms of CPU per tab per wall
second) and its resident memory before the tabs and with them (per tab); bytes per
second sent to a tab; per tab, Run click to the first movement of its simulated time, and
the simulated-time updates it received (protocol tabs) or saw change on the page
(browsers) per second, with the browsers' animation frames per second; the load average
and the workers' CPU beside it, as the machine is shared.

Figures only, no assertions. Talks only to 127.0.0.1, every loop is bounded, and it stops
by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import viser
import websockets
import zstandard
from websockets.typing import Subprotocol

from auv_ppc.bench.common import cpu_s, family, running_server
from auv_ppc.bench.web import ARGS, CHROMIUM
from web import plain

RUN_LABEL = "Run"
#: the run panel's time box, as expert mode and demo mode label it (web.plain)
SIM_TIME_LABELS = (plain.TIME_LABEL, plain.PLAIN_TIME_LABEL)
SIM_TIME_PATTERN = re.compile("^(" + "|".join(re.escape(label) for label in SIM_TIME_LABELS) + ")$")
#: a click that has not moved the run by then is sent again (the tab may still be wiring
#: its callbacks when the button first arrives), at most CLICK_TRIES times; long enough
#: that a full room's slower draws (web.live.DrawBudget) are not taken for a lost click,
#: which restarted runs by the hundred at 3 s
CLICK_RETRY_S = 10.0
CLICK_TRIES = 20
VIEWPORT = {"width": 1280, "height": 800}
#: what a browser's first message says of its camera (viser waits for one to take it as connected)
CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, -10.0, 10.0],
    "fov": 1.3,
    "near": 0.01,
    "far": 1000.0,
    "image_height": VIEWPORT["height"],
    "image_width": VIEWPORT["width"],
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


def rss_mib(pid: int) -> float:
    """Resident set size of one process (MiB), from /proc."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def viser_messages(frame: bytes, zstd: zstandard.ZstdDecompressor) -> tuple[list[dict], list[int]]:
    """The messages of one websocket frame viser sent (16 bytes of sizes, the zstd-compressed
    msgpack, then raw arrays, not decoded here), and the byte lengths of those arrays."""
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(zstd.decompress(frame[16 : 16 + compressed], max_output_size=size))
    return list(inner.get("messages", ())), list(inner.get("binaryBufferLengths", ()))


def array_bytes(value: Any, lengths: list[int]) -> int:
    """Bytes of the raw arrays a decoded message refers to (viser's ``__binary_index``)."""
    if isinstance(value, dict):
        if "__binary_index" in value:
            return lengths[int(value["__binary_index"])]
        return sum(array_bytes(v, lengths) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(array_bytes(v, lengths) for v in value)
    return 0


@dataclass
class Tab:
    """What one tab saw: bytes received, its clicks and its simulated time's changes."""

    name: str
    received: int = 0  # bytes, the whole connection
    sent: int = 0  # messages the tab sent the server (a browser's camera, clicks)
    #: message type -> [count, msgpack bytes, array bytes], while counting (one tab's breakdown)
    by_type: dict[str, list[int]] | None = None
    counting: bool = False
    clicks: list[float] = field(default_factory=list)  # monotonic times of Run clicks that started a run
    first_move_s: float | None = None  # the first run's click to its sim time first > 0
    moves: int = 0  # sim-time changes received (or seen on the page)
    frames: int = 0  # a browser's animation frames (None-like 0 for protocol tabs)
    runs: int = 0  # runs started
    error: str | None = None
    #: mark -> (bytes received, moves, frames, messages sent)
    window: dict[str, tuple[int, int, int, int]] = field(default_factory=dict)

    @property
    def moving(self) -> bool:
        return self.first_move_s is not None

    def mark(self, name: str) -> None:
        self.window[name] = (self.received, self.moves, self.frames, self.sent)
        self.counting = name == "start" and self.by_type is not None

    def in_window(self) -> tuple[int, int, int, int]:
        """Bytes received, moves, frames and messages sent between the marks."""
        start, end = self.window.get("start", (0, 0, 0, 0)), self.window.get("end", (0, 0, 0, 0))
        b, m, f, s = (e - s for s, e in zip(start, end))
        return b, m, f, s


class ProtocolTab:
    """A dashboard tab without a browser: a websocket client of the relay."""

    def __init__(self, port: int, tab: Tab):
        self.port, self.tab = port, tab
        self.run_uuid: str | None = None
        self.sim_uuid: str | None = None
        self.run_disabled = False
        self.sim_t = 0.0
        self._zstd = zstandard.ZstdDecompressor()
        self._ws: Any = None
        self._clicked_at: float | None = None
        self._tries = 0

    async def run(self, stop: asyncio.Event) -> None:
        try:
            async with websockets.connect(
                f"ws://127.0.0.1:{self.port}/",
                subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
                max_size=None,
                compression=None,
                open_timeout=60,
            ) as ws:
                self._ws = ws
                await ws.send(msgspec.msgpack.encode(CAMERA))
                reader = asyncio.create_task(self._read(ws))
                stopping = asyncio.create_task(stop.wait())
                await asyncio.wait([reader, stopping], return_when=asyncio.FIRST_COMPLETED)
                for task in (reader, stopping):
                    task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await task
        except (OSError, websockets.WebSocketException) as exc:
            self.tab.error = f"{type(exc).__name__}: {exc}"

    async def _read(self, ws: Any) -> None:
        while True:
            try:
                frame = await asyncio.wait_for(ws.recv(), CLICK_RETRY_S)
            except TimeoutError:
                await self._maybe_click()
                continue
            if not isinstance(frame, bytes):
                continue
            self.tab.received += len(frame)
            messages, lengths = viser_messages(frame, self._zstd)
            for m in messages:
                self._seen(m)
                if self.tab.counting and self.tab.by_type is not None:
                    row = self.tab.by_type.setdefault(str(m.get("type")), [0, 0, 0])
                    row[0] += 1
                    row[1] += len(msgspec.msgpack.encode(m))
                    row[2] += array_bytes(m, lengths)
            await self._maybe_click()

    def _seen(self, m: dict) -> None:
        kind = m.get("type")
        if kind == "GuiButtonMessage" and m.get("props", {}).get("label") == RUN_LABEL:
            self.run_uuid = m["uuid"]
            self.run_disabled = bool(m["props"].get("disabled"))
        elif kind == "GuiNumberMessage" and m.get("props", {}).get("label") in SIM_TIME_LABELS:
            self.sim_uuid = m["uuid"]
        elif kind == "GuiUpdateMessage":
            updates = m.get("updates", {})
            if m.get("uuid") == self.run_uuid and "disabled" in updates:
                self.run_disabled = bool(updates["disabled"])
                if self.run_disabled and self._clicked_at is not None:  # the run started
                    self.tab.clicks.append(self._clicked_at)
                    self.tab.runs += 1
                    self._clicked_at, self._tries = None, 0
            elif isinstance(updates.get("content"), str) and "**Error:**" in updates["content"]:
                self.tab.error = updates["content"][:200]  # what the tab says went wrong
            elif m.get("uuid") == self.sim_uuid and "value" in updates:
                t = float(updates["value"])
                if t != self.sim_t and t > 0:
                    self.tab.moves += 1
                    if self.tab.first_move_s is None and self.tab.clicks:
                        self.tab.first_move_s = time.monotonic() - self.tab.clicks[0]
                self.sim_t = t

    async def _maybe_click(self) -> None:
        """Press Run when it is there and enabled (a run has not started, or has ended)."""
        if self.run_uuid is None or self.run_disabled or self._ws is None:
            return
        now = time.monotonic()
        if self._clicked_at is not None and now - self._clicked_at < CLICK_RETRY_S:
            return
        if self._tries >= CLICK_TRIES:
            self.tab.error = self.tab.error or f"Run pressed {CLICK_TRIES} times, no run started"
            return
        self._tries += 1
        self._clicked_at = now
        click = {"type": "GuiUpdateMessage", "uuid": self.run_uuid, "updates": {"value": True}}
        await self._ws.send(msgspec.msgpack.encode(click))
        self.tab.sent += 1


#: installed in a browser page: counts changes of the Sim time box's value and animation frames
PAGE_PROBE = """
el => {
  const probe = {moves: 0, frames: 0, last: el.value};
  window.__room = probe;
  setInterval(() => {
    if (el.value !== probe.last) { probe.last = el.value; if (parseFloat(el.value) > 0) probe.moves++; }
  }, 10);
  const tick = () => { probe.frames++; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
}
"""
PAGE_COUNTS = "() => window.__room ? [window.__room.moves, window.__room.frames] : [0, 0]"


class Browsers(threading.Thread):
    """K chromium pages in one thread (Playwright's sync API lives in the thread that made it):
    each opens the dashboard and waits for it, then all click Run; while the bench runs, a
    page whose run has ended presses Run again. Its pages' events (the bytes they receive)
    are handed to Python only while the thread calls into Playwright, so it polls them
    every ``POLL_MS``; the main thread takes the window's marks from what it last read."""

    POLL_MS = 200

    def __init__(self, base: str, tabs: list[Tab], stop: threading.Event, start_timeout: float):
        super().__init__(name="room-browsers", daemon=True)
        self.base, self.tabs, self.stop, self.start_timeout = base, tabs, stop, start_timeout
        self.ready = threading.Event()  # every page has moved, or gave up
        self.error: str | None = None

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # reported with the figures
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.ready.set()

    def _run(self) -> None:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            try:
                pages = [self._open(browser, tab) for tab in self.tabs]
                for page, tab in zip(pages, self.tabs):
                    page.get_by_role("button", name=RUN_LABEL).first.click()
                    tab.clicks.append(time.monotonic())
                    tab.runs += 1
                give_up = time.monotonic() + self.start_timeout
                deadline = time.monotonic() + 3600  # bounded: the main thread sets stop long before
                while not self.stop.is_set() and time.monotonic() < deadline:
                    for page, tab in zip(pages, self.tabs):
                        self._check(page, tab)
                    if all(t.moving for t in self.tabs) or time.monotonic() > give_up:
                        self.ready.set()
                    pages[0].wait_for_timeout(self.POLL_MS)  # pumps every page's events
            finally:
                browser.close()

    def _open(self, browser: Any, tab: Tab) -> Any:
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        page.set_default_timeout(1000 * self.start_timeout)

        def counted(ws: Any) -> None:
            def received(payload: bytes | str) -> None:
                tab.received += len(payload)

            def sent(payload: bytes | str) -> None:
                tab.sent += 1

            ws.on("framereceived", received)
            ws.on("framesent", sent)

        page.on("websocket", counted)
        page.goto(self.base + "/")
        page.get_by_role("button", name=RUN_LABEL).first.wait_for()
        page.get_by_label(SIM_TIME_PATTERN).evaluate(PAGE_PROBE)
        page.wait_for_timeout(2000)  # the scene and plots drawn, as a person waits to see them
        return page

    def _check(self, page: Any, tab: Tab) -> None:
        """The page's counts; its first movement (as the real-browser bench reads it: the Sim
        time box above 0); Run pressed again once its run has ended."""
        moves, frames = page.evaluate(PAGE_COUNTS)
        tab.moves, tab.frames = int(moves), int(frames)
        if not tab.moving and float(page.get_by_label(SIM_TIME_PATTERN).input_value() or 0) > 0:
            tab.first_move_s = time.monotonic() - tab.clicks[0]
        if tab.moving and page.get_by_role("button", name=RUN_LABEL).first.is_enabled():
            page.get_by_role("button", name=RUN_LABEL).first.click()
            tab.clicks.append(time.monotonic())
            tab.runs += 1


def room_env(tabs: int, workers: int | None) -> dict[str, str]:
    """Settings for ``tabs`` runs at once from the one client 127.0.0.1: the server's own
    number of workers (each hosts many runs) unless ``workers`` is given, and quotas that
    are not what is measured."""
    n = max(tabs, 1)
    env = {} if workers is None else {"AUV_PPC_WORKERS": str(workers)}
    return env | {
        "AUV_PPC_MAX_RUNS_PER_CLIENT": str(2 * n + 4),
        "AUV_PPC_MAX_QUEUED_RUNS": str(2 * n + 4),
        "AUV_PPC_MAX_CREATIONS_PER_MINUTE": str(max(60.0, 20.0 * n)),
        "AUV_PPC_CREATION_BURST": str(2 * n + 4),
    }


@dataclass
class Figures:
    tabs: list[Tab]
    seconds: float
    cpu_server_s: float
    cpu_workers_s: float
    rss_before: float
    rss_after: float
    load: tuple[float, float, float]
    setup_s: float
    browser_error: str | None = None

    @property
    def n(self) -> int:
        return len(self.tabs)

    def lines(self) -> Iterator[str]:
        n, s = max(self.n, 1), self.seconds
        moving = [t for t in self.tabs if t.moving]
        yield (
            f"{self.n} tabs ({sum(1 for t in self.tabs if t.name.startswith('browser'))} browsers), "
            f"{len(moving)} moving; measured {s:.1f} s after {self.setup_s:.1f} s of opening and clicking; "
            f"load average {self.load[0]:.2f} {self.load[1]:.2f} {self.load[2]:.2f} on {os.cpu_count()} cores"
        )
        yield (
            f"  server CPU: {1000 * self.cpu_server_s / s / n:.1f} ms per tab per second "
            f"({100 * self.cpu_server_s / s:.0f} % of a core for all); workers "
            f"{100 * self.cpu_workers_s / s:.0f} % of a core"
        )
        # a loaded machine draws less often (frames conflate): the cost of a draw is the
        # figure to compare across runs, with the frames' handling between draws in it
        draws = sum(t.in_window()[1] for t in self.tabs)
        if draws:
            yield (
                f"  server CPU per draw: {1000 * self.cpu_server_s / draws:.1f} ms "
                f"({draws / s:.0f} draws/s over all tabs)"
            )
        yield (
            f"  server RSS: {self.rss_before:.0f} MiB before the tabs, {self.rss_after:.0f} MiB with them "
            f"({(self.rss_after - self.rss_before) / n:.2f} MiB per tab)"
        )
        for kind in ("protocol", "browser"):
            group = [t for t in self.tabs if t.name.startswith(kind)]
            if not group:
                continue
            win = [t.in_window() for t in group]
            rate = [w[0] / s / 1024 for w in win]
            moves = [w[1] / s for w in win]
            firsts = sorted(1000 * t.first_move_s for t in group if t.first_move_s is not None)
            first = (
                f"median {statistics.median(firsts):.0f} ms, max {firsts[-1]:.0f} ms"
                if firsts
                else "none moved"
            )
            yield (
                f"  {kind} tabs ({len(group)}): {statistics.mean(rate):.1f} KiB/s each "
                f"(min {min(rate):.1f}, max {max(rate):.1f}); "
                f"sim-time updates {statistics.mean(moves):.1f}/s "
                f"(min {min(moves):.1f}); click to first movement {first}; "
                f"runs started {sum(t.runs for t in group)}"
            )
            if kind == "browser":
                frames = [w[2] / s for w in win]
                up = [w[3] / s for w in win]
                yield (
                    f"    browser animation frames {statistics.mean(frames):.1f}/s (min {min(frames):.1f}); "
                    f"messages sent to the server {statistics.mean(up):.1f}/s"
                )
        counted = next((t for t in self.tabs if t.by_type), None)
        if counted is not None and counted.by_type:
            yield f"  what {counted.name} received a second, by message type (msgpack before zstd, arrays):"
            rows = sorted(counted.by_type.items(), key=lambda kv: -(kv[1][1] + kv[1][2]))
            for kind, (count, packed, arrays) in rows[:12]:
                yield (
                    f"    {kind:<34} {count / s:6.1f}/s  {packed / s / 1024:7.1f} KiB/s msgpack  "
                    f"{arrays / s / 1024:7.1f} KiB/s arrays"
                )
        errors = [f"{t.name}: {t.error}" for t in self.tabs if t.error]
        if self.browser_error:
            errors.insert(0, f"browsers: {self.browser_error}")
        for e in errors[:10]:
            yield f"  ! {e}"


async def measure(
    base: str,
    server_pid: int,
    tabs: int,
    browsers: int,
    seconds: float,
    start_timeout: float = 180.0,
    stagger_s: float = 0.05,
    profile: Path | None = None,
) -> Figures:
    """Open the tabs against the server at ``base``, wait for their runs to move, and measure
    ``seconds`` of the room."""
    port = int(base.rsplit(":", 1)[1])
    rss_before = rss_mib(server_pid)
    n_proto = max(0, tabs - browsers)
    proto = [ProtocolTab(port, Tab(f"protocol {i}", by_type={} if i == 0 else None)) for i in range(n_proto)]
    btabs = [Tab(f"browser {i}") for i in range(tabs - n_proto)]
    stop = asyncio.Event()
    bstop = threading.Event()
    t_setup = time.monotonic()
    thread = Browsers(base, btabs, bstop, start_timeout) if btabs else None
    if thread is not None:
        thread.start()
    tasks = []
    for p in proto:
        tasks.append(asyncio.create_task(p.run(stop)))
        await asyncio.sleep(stagger_s)
    all_tabs = [p.tab for p in proto] + btabs
    try:
        deadline = time.monotonic() + start_timeout
        while time.monotonic() < deadline:
            proto_ok = all(p.tab.moving or p.tab.error for p in proto)
            if proto_ok and (thread is None or thread.ready.is_set()):
                break
            await asyncio.sleep(0.1)
        setup_s = time.monotonic() - t_setup
        fam = family(server_pid)
        cpu0 = {p: cpu_s(p) or 0.0 for p in fam}
        spy = None
        if profile is not None:  # py-spy (not a dependency: installed by whoever profiles)
            spy = subprocess.Popen(
                ["py-spy", "record", "--pid", str(server_pid), "--duration", str(max(1, int(seconds)))]
                + ["--format", "raw", "--threads", "--nonblocking", "-o", str(profile)],
                stdout=subprocess.DEVNULL,
            )
        t0 = time.monotonic()
        for tab in all_tabs:  # a browser tab's counts as its thread last read them
            tab.mark("start")
        await asyncio.sleep(seconds)
        for tab in all_tabs:
            tab.mark("end")
        elapsed = time.monotonic() - t0
        cpu = {p: (cpu_s(p) or cpu0[p]) - cpu0[p] for p in fam}
        rss_after = rss_mib(server_pid)
        load = os.getloadavg()
        if spy is not None:
            await asyncio.to_thread(spy.wait, 60)
    finally:
        stop.set()
        bstop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        if thread is not None:
            await asyncio.to_thread(thread.join, 60)
    return Figures(
        tabs=all_tabs,
        seconds=elapsed,
        cpu_server_s=cpu[server_pid],
        cpu_workers_s=sum(v for p, v in cpu.items() if p != server_pid),
        rss_before=rss_before,
        rss_after=rss_after,
        load=load,
        setup_s=setup_s,
        browser_error=thread.error if thread is not None else None,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m auv_ppc.bench.room", description=__doc__.split("\n")[0])
    ap.add_argument("--tabs", type=int, default=10, help="tabs open at once, browsers included (default 10)")
    ap.add_argument("--browsers", type=int, default=1, help="of them, real chromium pages (default 1)")
    ap.add_argument("--seconds", type=float, default=15.0, help="wall seconds measured (default 15)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: the server's own)")
    ap.add_argument(
        "--py-spy",
        type=Path,
        default=None,
        metavar="FILE",
        help="profile the server over the window (py-spy on PATH)",
    )
    args = ap.parse_args(argv)
    if args.tabs < 1 or not 0 <= args.browsers <= args.tabs or args.seconds <= 0:
        ap.error("need --tabs >= 1, 0 <= --browsers <= --tabs and --seconds > 0")
    if args.browsers and not Path(CHROMIUM).exists():
        print(f"{CHROMIUM} is missing (apt-get install chromium)", file=sys.stderr)
        return 2
    env = room_env(args.tabs, args.workers)
    try:
        with running_server(env, ready_timeout=600) as (base, proc, warm):
            workers = env.get("AUV_PPC_WORKERS", "the default number of")
            print(f"server ready in {warm:.1f} s with {workers} workers")
            figures = asyncio.run(
                measure(base, proc.pid, args.tabs, args.browsers, args.seconds, profile=args.py_spy)
            )
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    for line in figures.lines():
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
