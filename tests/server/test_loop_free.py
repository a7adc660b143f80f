"""Work that grows with what is stored runs off the event loop, which answers health,
controls and frames for everyone (issue 20: a listing of the room's 160 runs held the loop
for 170 ms of CPU while 50 runs streamed)."""

from __future__ import annotations

import asyncio

import pytest

import server.api.runs as runs_api
import server.service as service_module

from .conftest import start, wait_status

pytestmark = pytest.mark.timeout(120)


def on_loop() -> bool:
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return False
    return True


def test_the_run_history_is_built_and_serialised_off_the_event_loop(client, monkeypatch):
    for _ in range(3):
        run = start(client, overrides={"duration": 0.2}, speed="max")
        wait_status(client, run["id"], ("finished", "failed"))
    where: dict[str, list[bool]] = {"views": [], "public": []}
    stored_view, public = service_module.stored_view, runs_api.public

    def spy_view(*args):
        where["views"].append(on_loop())
        return stored_view(*args)

    def spy_public(*args):
        where["public"].append(on_loop())
        return public(*args)

    monkeypatch.setattr(service_module, "stored_view", spy_view)
    monkeypatch.setattr(runs_api, "public", spy_public)
    r = client.get("/api/runs?limit=500")
    assert r.status_code == 200 and len(r.json()["data"]) >= 3
    assert r.headers["content-type"] == "application/json"
    # every stored run's view, and every public model of the page, was made on a thread
    assert len(where["views"]) >= 3 and not any(where["views"])
    assert len(where["public"]) == len(r.json()["data"]) and not any(where["public"])
