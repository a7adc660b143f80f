"""The thread/loop bridge and the gain coalescer (web.bridge, web.coalescer): the dashboard's
one locking policy is that a tab's state changes on the event loop only."""

from __future__ import annotations

import asyncio
import threading

import pytest

from web.bridge import Bridge
from web.coalescer import Coalescer

pytestmark = pytest.mark.timeout(30)


def test_work_from_another_thread_runs_on_the_loop_and_work_on_the_loop_runs_at_once():
    async def main():
        loop = asyncio.get_running_loop()
        bridge = Bridge(loop)
        seen: list[tuple[str, bool]] = []

        def record(what: str) -> None:
            seen.append((what, threading.current_thread() is threading.main_thread()))

        # from a viser-like thread: deferred to the loop (the main thread here)
        thread = threading.Thread(target=lambda: bridge.call(record, "from a thread"))
        thread.start()
        thread.join()
        assert seen == []  # not run in the calling thread
        await asyncio.sleep(0.05)
        assert seen == [("from a thread", True)]
        # on the loop: at once, so a flag set around our own write is still seen
        bridge.call(record, "on the loop")
        assert seen[-1] == ("on the loop", True)

    asyncio.run(main())


def test_a_failed_action_is_reported_in_words_and_a_cancelled_one_is_not():
    async def main():
        said: list[str] = []
        bridge = Bridge(asyncio.get_running_loop(), on_error=said.append)

        class Refused(Exception):
            detail = "run abc has ended"

        async def fails() -> None:
            raise Refused()

        def also_fails() -> None:
            raise ValueError("bad value")

        bridge.spawn(fails())
        threading.Thread(target=lambda: bridge.spawn(fails())).start()
        bridge.call(also_fails)
        for _ in range(50):
            await asyncio.sleep(0.01)
            if len(said) == 3:
                break
        assert sorted(said) == [
            "**Error:** bad value",
            "**Error:** run abc has ended",
            "**Error:** run abc has ended",
        ]

        async def forever() -> None:
            await asyncio.sleep(3600)

        bridge.spawn(forever())
        await asyncio.sleep(0)
        for task in asyncio.all_tasks():
            if task is not asyncio.current_task():
                task.cancel()
        await asyncio.sleep(0.01)
        assert len(said) == 3  # a cancel is no error

    asyncio.run(main())


def test_a_burst_of_changes_goes_on_as_one_merged_change_and_the_next_burst_as_another():
    async def main():
        flushed: list[dict] = []
        c = Coalescer(Bridge(asyncio.get_running_loop()), 0.05, flushed.append)
        c.add({"K2": 500.0})
        c.add({"K2": 600.0, "delta": 0.02})  # a later value of a key wins
        c.add({"gamma": 2.0})
        assert flushed == [] and c.pending == {"K2": 600.0, "delta": 0.02, "gamma": 2.0}
        await asyncio.sleep(0.15)
        assert flushed == [{"K2": 600.0, "delta": 0.02, "gamma": 2.0}]
        assert c.pending == {}
        c.add({"K2": 700.0})
        await asyncio.sleep(0.15)
        assert flushed[1:] == [{"K2": 700.0}]

    asyncio.run(main())
