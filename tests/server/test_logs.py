"""No token in any log line (issue 25 item 5): at ``--log-level info`` uvicorn's access log
and its websocket lines printed ``?token=`` (the server's and the admin's) and
``?run_token=`` in clear, 46 lines of one session holding the server token."""

from __future__ import annotations

import asyncio

import httpx
import pytest
from websockets.asyncio.client import connect

from .conftest import DEMO, JSON_HEADERS, ServerProcess

pytestmark = pytest.mark.timeout(300)

SERVER_TOKEN = "server-token-for-the-log-test-0123"
ADMIN_TOKEN = "admin-token-for-the-log-test-4567"


async def _stream(url: str) -> None:
    async with connect(url, open_timeout=10, compression=None) as ws:
        await asyncio.wait_for(ws.recv(), 10)


def test_no_token_reaches_the_log_at_info(tmp_path):
    s = ServerProcess(
        tmp_path / "data",
        tmp_path / "server.log",
        workers=1,
        token=SERVER_TOKEN,
        admin_token=ADMIN_TOKEN,
        log_level="info",
    )
    try:
        s.wait_ready()
        browser = httpx.Client(base_url=s.base, timeout=10)
        for token in (SERVER_TOKEN, ADMIN_TOKEN, "a-wrong-guess-of-a-token"):
            browser.get(f"/?token={token}", follow_redirects=False)
            browser.get(f"/api/runs?token={token}")
        bearer = {**JSON_HEADERS, "Authorization": f"Bearer {SERVER_TOKEN}"}
        r = browser.post("/api/runs", json={"preset": DEMO, "overrides": {"duration": 30}}, headers=bearer)
        assert r.status_code == 201, r.text
        run = r.json()
        run_token = run["control_token"]
        ws = f"{s.ws_base}/ws/runs/{run['id']}"
        asyncio.run(_stream(f"{ws}?token={SERVER_TOKEN}&run_token={run_token}"))
        browser.post(f"/api/runs/{run['id']}/pause", headers={**bearer, "X-Run-Token": run_token})
        browser.delete(f"/api/runs/{run['id']}", headers={**bearer, "X-Run-Token": run_token})
        browser.close()
    finally:
        s.stop()
    log = s.log()
    # the requests were logged (so the check below had lines to find the tokens in) ...
    assert "GET /?token=[redacted]" in log and "run_token=[redacted]" in log, log[-3000:]
    # ... and no line holds a token
    for secret in (SERVER_TOKEN, ADMIN_TOKEN, run_token, "a-wrong-guess-of-a-token"):
        lines = [line for line in log.splitlines() if secret in line]
        assert lines == [], lines[:5]
