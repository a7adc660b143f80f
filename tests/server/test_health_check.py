"""``auv-ppc health``, the image's HEALTHCHECK: exit 0 only when /api/health says ready."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from auv_ppc.cli import main
from tests.server.conftest import ROOT, free_port


class _Health(BaseHTTPRequestHandler):
    body = b"{}"
    code = 200

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        self.send_response(self.code)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, format, *args) -> None:  # quiet
        pass


@pytest.fixture
def fake_health() -> Iterator[tuple[int, type[_Health]]]:
    """A loopback server answering /api/health with ``handler.body`` (set by the test)."""
    handler = type("Handler", (_Health,), {})
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.server_address[1], handler
    server.shutdown()
    server.server_close()


def _health(status: str, ready: bool, size: int = 2) -> bytes:
    workers = {"size": size, "alive": size, "ready": size if ready else 0, "busy": 0, "ready_after_s": None}
    return json.dumps({"status": status, "ready": ready, "workers": workers}).encode()


@pytest.mark.parametrize(
    ("status", "ready", "code"),
    [("ok", True, 0), ("starting", False, 1), ("degraded", False, 1)],
)
def test_health_passes_only_when_every_worker_is_ready(fake_health, capsys, status, ready, code):
    port, handler = fake_health
    handler.body = _health(status, ready)
    assert main(["health", "--port", str(port)]) == code
    out = capsys.readouterr()
    assert f"{status}: {2 if ready else 0} of 2 workers ready" in (out.out if ready else out.err)


@pytest.mark.parametrize(
    ("code", "body"),
    [(200, b"not json"), (200, b"[true]"), (200, b'{"status": "ok", "ready": "yes"}'), (503, b"{}")],
)
def test_health_fails_on_anything_but_a_ready_answer(fake_health, capsys, code, body):
    port, handler = fake_health
    handler.code, handler.body = code, body
    assert main(["health", "--url", f"http://127.0.0.1:{port}/api/health", "--timeout", "5"]) == 1


def test_health_fails_when_nothing_answers(capsys):
    assert main(["health", "--port", str(free_port()), "--timeout", "2"]) == 1
    assert "health: http://127.0.0.1:" in capsys.readouterr().err


def test_health_reads_the_port_from_the_environment(fake_health, monkeypatch):
    port, handler = fake_health
    handler.body = _health("ok", True)
    monkeypatch.setenv("AUV_PPC_PORT", str(port))
    assert main(["health"]) == 0


def test_health_of_a_real_server(server_factory, tmp_path):
    server = server_factory(tmp_path / "data", workers=1)
    server.wait_ready()
    done = subprocess.run(
        [sys.executable, "-m", "auv_ppc", "health", "--port", str(server.port)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok: 1 of 1 workers ready"
