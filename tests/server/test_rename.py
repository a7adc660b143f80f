"""A run's label of a person's own (RunService.rename, issue 22 item 12): given live or
ended, shown by every view of it, stored so that it outlives the server."""

from __future__ import annotations

import asyncio

import pytest

from server.exceptions import InvalidInput, NotFound
from server.model import RunOptions
from server.service import RunService
from sim_core.presets import load_preset, with_overrides
from tests.server.conftest import test_settings

pytestmark = pytest.mark.timeout(240)


def test_a_label_given_while_live_is_kept_through_its_end_and_a_restart(tmp_path):
    async def go() -> None:
        settings = test_settings(tmp_path, workers=1, warmup=False)
        service = RunService(settings)
        await service.start()
        try:
            await service.wait_ready()
            sc = with_overrides(load_preset("demo-circle"), {"duration": 600.0})
            run = await service.create(sc, RunOptions(speed=1, paused=True))
            assert run.label is None
            renamed = await service.rename(run.id, " K2\tsweep,\n first ")
            assert renamed.label == "K2 sweep, first" and renamed.live
            assert (await service.get(run.id)).label == "K2 sweep, first"
            await service.cancel(run.id)
            while (await service.get(run.id)).live:
                await asyncio.sleep(0.05)
            page = await service.list_runs(0, 5)
            assert [r.label for r in page.data] == ["K2 sweep, first"]
            with pytest.raises(InvalidInput, match="a label is at most 80 characters; this one has 81"):
                await service.rename(run.id, "y" * 81)
            with pytest.raises(NotFound):
                await service.rename("nope", "x")
        finally:
            await service.stop()
        service = RunService(settings)  # the next server, on the same file
        await service.start()
        try:
            assert (await service.get(run.id)).label == "K2 sweep, first"
            assert (await service.rename(run.id, "")).label is None  # no words: cleared
            assert (await service.get(run.id)).label is None
        finally:
            await service.stop()

    asyncio.run(go())
