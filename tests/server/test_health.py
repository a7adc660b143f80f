"""``GET /api/health`` says when the workers are ready: ``starting`` while they warm up after
the start, ``ok`` once every one is, ``degraded`` while a dead one's replacement warms up."""

from __future__ import annotations

import asyncio
import os
import signal

import pytest

from server.app import create_app
from server.service import RunService

from .conftest import KeepingClient, test_settings, wait_for

pytestmark = pytest.mark.timeout(180)


def _consistent(h: dict) -> dict:
    """The readiness fields agree with each other in every answer."""
    w = h["workers"]
    assert h["ready"] == (w["ready"] == w["size"]), h
    assert (h["status"] == "starting") == (w["ready_after_s"] is None), h
    if h["status"] == "ok":
        assert h["ready"], h
    return h


async def _health_once_the_death_is_seen(service, slot) -> object:
    """Kill a slot's worker and take the health in the loop turn its exit is handled: its
    replacement's Ready arrives only as a later loop callback, so this cannot miss the
    ``degraded`` state however fast the replacement is (a forked worker takes milliseconds)."""
    gen = slot.gen
    os.kill(slot.pid, signal.SIGKILL)
    while slot.gen == gen and slot.state != "dead":
        await asyncio.sleep(0)  # every loop turn, so the exit is seen in the turn it is handled
    return service.health()


def test_health_is_starting_right_after_the_start_then_ok(tmp_path):
    async def go():
        service = RunService(test_settings(tmp_path, workers=2))
        await service.start()
        try:
            # the workers' Ready messages arrive as loop callbacks, and none has run since
            # the pool started within start(): this answer is the one before any is ready
            first = service.health()
            assert first.status == "starting" and first.ready is False
            assert first.workers.size == 2 and first.workers.ready == 0
            assert first.workers.ready_after_s is None
            health = await asyncio.wait_for(service.wait_ready(), 150)
            assert health.status == "ok" and health.ready
            assert health.workers.ready == health.workers.size == 2
            assert health.workers.ready_after_s is not None and health.workers.ready_after_s > 0
        finally:
            await service.stop()

    asyncio.run(go())


def test_health_is_ok_when_ready_and_degraded_while_a_dead_worker_is_replaced(tmp_path):
    with KeepingClient(create_app(test_settings(tmp_path, workers=2))) as client:
        service = client.app.state.service
        # the service's own wait (the one `auv-ppc serve` prints its line after)
        health = client.portal.call(asyncio.wait_for, service.wait_ready(), 150)
        assert health.status == "ok" and health.ready
        after = health.workers.ready_after_s
        assert after is not None and after > 0
        rest, served = client.get("/api/health").json(), health.model_dump(mode="json")
        # the disk's free space is measured at each answer (other processes write too)
        rest["storage"].pop("free_bytes"), served["storage"].pop("free_bytes")
        assert _consistent(rest) == served

        # a worker dies: degraded (not ready) until its replacement is warm, then ok again;
        # the time of the first readiness stays
        seen = client.portal.call(_health_once_the_death_is_seen, service, service.pool.slots[0])
        _consistent(seen.model_dump(mode="json"))
        assert seen.status == "degraded" and seen.ready is False and seen.workers.ready == 1
        again = wait_for(
            lambda: (h := _consistent(client.get("/api/health").json()))["status"] == "ok" and h,
            150,
            what="the replacement to be ready",
        )
        assert again["ready"] and again["workers"]["ready"] == 2
        assert again["workers"]["ready_after_s"] == after
        # waiting again returns at once: the first readiness is remembered
        assert client.portal.call(asyncio.wait_for, service.wait_ready(), 5).ready
