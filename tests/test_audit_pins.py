"""scripts/audit_pins.py against a fake PyPI JSON API on loopback (no network)."""

from __future__ import annotations

import importlib.util
import json
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "audit_pins.py"

VULN = {
    "id": "PYSEC-0000-1",
    "aliases": ["CVE-0000-1", "GHSA-xxxx-yyyy-zzzz"],
    "fixed_in": ["2.0.1"],
    "withdrawn": None,
}
#: what the fake serves: path -> JSON (anything else is a 404, as this machine's PyPI access
#: answers the release endpoint)
PAGES: dict[str, object] = {
    # the release endpoint answers for this one: its own advisories count
    "/pypi/old-but-known/1.0/json": {"info": {"version": "1.0"}, "vulnerabilities": [VULN]},
    # project endpoint only, the pin is the latest release: audited from it
    "/pypi/clean/json": {"info": {"version": "3.1"}, "vulnerabilities": []},
    # the same advisory under its GHSA id, naming the PYSEC one: reported once
    "/pypi/vulnerable/json": {
        "info": {"version": "2.0"},
        "vulnerabilities": [VULN, {**VULN, "id": "GHSA-xxxx-yyyy-zzzz", "aliases": ["PYSEC-0000-1"]}],
    },
    "/pypi/withdrawn/json": {
        "info": {"version": "1.0"},
        "vulnerabilities": [{**VULN, "withdrawn": "2026-01-01T00:00:00Z"}],
    },
    # the pin is behind the latest release: cannot be audited here
    "/pypi/behind/json": {"info": {"version": "9.0"}, "vulnerabilities": []},
}


@pytest.fixture(scope="module")
def audit_pins() -> ModuleType:
    spec = importlib.util.spec_from_file_location("audit_pins", SCRIPT)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    sys.modules["audit_pins"] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


class _PyPI(BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        page = PAGES.get(self.path)
        self.send_response(404 if page is None else 200)
        self.end_headers()
        if page is not None:
            self.wfile.write(json.dumps(page).encode())

    def log_message(self, format, *args) -> None:
        pass


@pytest.fixture
def pypi(monkeypatch, audit_pins) -> Iterator[str]:
    server = ThreadingHTTPServer(("127.0.0.1", 0), _PyPI)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{server.server_address[1]}/pypi"
    monkeypatch.setattr(audit_pins, "PYPI", base)
    monkeypatch.setattr(audit_pins.audit, "__defaults__", (base,))
    yield base
    server.shutdown()
    server.server_close()


def _run(audit_pins, tmp_path, lines, *args) -> int:
    path = tmp_path / "constraints.txt"
    path.write_text("# a comment\n" + "\n".join(lines) + "\n")
    return audit_pins.main([str(path), "--timeout", "5", *args])


def test_clean_pins_pass_and_pins_behind_are_listed(pypi, audit_pins, tmp_path, capsys):
    assert _run(audit_pins, tmp_path, ["clean==3.1", "withdrawn==1.0", "behind==1.0"]) == 0
    out = capsys.readouterr().out
    assert "2 of 3 pins audited" in out and "0 with a known vulnerability" in out
    assert "behind==1.0 (latest 9.0)" in out
    # --strict: a pin that cannot be audited fails
    assert _run(audit_pins, tmp_path, ["clean==3.1", "behind==1.0"], "--strict") == 1


def test_a_vulnerable_pin_fails_once_per_advisory(pypi, audit_pins, tmp_path, capsys):
    assert _run(audit_pins, tmp_path, ["clean==3.1", "vulnerable==2.0", "old-but-known==1.0"]) == 1
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("VULNERABLE")]
    assert len(lines) == 2, out
    assert "vulnerable==2.0: PYSEC-0000-1 / CVE-0000-1 / GHSA-xxxx-yyyy-zzzz; fixed in: 2.0.1" in out
    assert "1 from their release's advisories" in out


def test_an_ignored_advisory_passes_with_its_reason(pypi, audit_pins, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(audit_pins, "IGNORED", {"CVE-0000-1": "the affected API is not used"})
    assert _run(audit_pins, tmp_path, ["vulnerable==2.0"]) == 0
    assert "ignored (the affected API is not used): vulnerable==2.0" in capsys.readouterr().out


def test_nothing_audited_or_unknown_packages_fail(pypi, audit_pins, tmp_path, capsys):
    assert _run(audit_pins, tmp_path, ["behind==1.0"]) == 1  # no pin audited at all
    assert _run(audit_pins, tmp_path, ["clean==3.1", "no-such-package==1.0"]) == 1
    assert "no-such-package==1.0: not on PyPI" in capsys.readouterr().err
    assert _run(audit_pins, tmp_path, []) == 1  # no pins in the file


def test_the_shipped_constraints_pin_every_line(audit_pins):
    text = (SCRIPT.parents[1] / "constraints.txt").read_text().splitlines()
    entries = [line for line in text if line.strip() and not line.startswith("#")]
    assert len(audit_pins.pins(SCRIPT.parents[1] / "constraints.txt")) == len(entries) > 50
