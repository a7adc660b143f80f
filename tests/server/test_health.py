"""``GET /api/health`` says when the workers are ready: ``starting`` while they warm up after
the start, ``ok`` once every one is, ``degraded`` while a dead one's replacement warms up."""

from __future__ import annotations

import asyncio
import os
import signal

import pytest
from starlette.testclient import TestClient

from server.app import create_app

from .conftest import test_settings, wait_for

pytestmark = pytest.mark.timeout(180)


def _consistent(h: dict) -> dict:
    """The readiness fields agree with each other in every answer."""
    w = h["workers"]
    assert h["ready"] == (w["ready"] == w["size"]), h
    assert (h["status"] == "starting") == (w["ready_after_s"] is None), h
    if h["status"] == "ok":
        assert h["ready"], h
    return h


def test_health_is_starting_until_every_worker_is_ready_then_ok_and_degraded_while_one_is_replaced(
    tmp_path,
):
    with TestClient(create_app(test_settings(tmp_path, workers=2))) as client:
        # asked a few milliseconds after the pool started: a worker is ready only once it
        # has imported numba and compiled (or loaded) the simulation, which takes seconds
        first = _consistent(client.get("/api/health").json())
        assert first["status"] == "starting" and first["ready"] is False
        assert first["workers"]["size"] == 2 and first["workers"]["ready"] < 2

        service = client.app.state.service
        # the service's own wait (the one `auv-ppc serve` prints its line after)
        health = client.portal.call(asyncio.wait_for, service.wait_ready(), 150)
        assert health.status == "ok" and health.ready
        assert health.workers.ready == health.workers.size == 2
        assert health.workers.ready_after_s is not None and health.workers.ready_after_s > 0
        after = health.workers.ready_after_s
        assert _consistent(client.get("/api/health").json()) == health.model_dump(mode="json")

        # a worker dies: degraded (not ready) until its replacement is warm, then ok again;
        # the time of the first readiness stays
        os.kill(service.pool.slots[0].pid, signal.SIGKILL)
        seen = wait_for(
            lambda: (h := _consistent(client.get("/api/health").json()))["status"] == "degraded" and h,
            60,
            what="the health to say degraded",
        )
        assert seen["ready"] is False and seen["workers"]["ready"] == 1
        again = wait_for(
            lambda: (h := _consistent(client.get("/api/health").json()))["status"] == "ok" and h,
            150,
            what="the replacement to be ready",
        )
        assert again["ready"] and again["workers"]["ready"] == 2
        assert again["workers"]["ready_after_s"] == after
        # waiting again returns at once: the first readiness is remembered
        assert client.portal.call(asyncio.wait_for, service.wait_ready(), 5).ready
