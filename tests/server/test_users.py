"""The users file (issue 25 item 3): ``auv-ppc user add NAME`` and ``serve --users FILE``.

Each user's token lets them in and names them: their quotas are their own, they control the
runs and studies they started with that token alone, and no one else's. Checked against a
real uvicorn, the two users on one address (so that only their tokens tell them apart).
"""

from __future__ import annotations

import stat

import httpx
import pytest

from auv_ppc.cli import main
from server.quotas import client_key
from server.security import Guard, user_name
from server.settings import Settings
from server.users import UsersFileError, add_user, read_users
from tests.server.conftest import DEMO, JSON_HEADERS, wait_for, wait_status

pytestmark = pytest.mark.timeout(240)


def _bearer(token: str) -> dict[str, str]:
    return {**JSON_HEADERS, "Authorization": f"Bearer {token}"}


# --- the file --------------------------------------------------------------------------------


def test_user_add_prints_a_new_token_once_and_keeps_only_its_hash(tmp_path, capsys):
    path = tmp_path / "users.txt"
    assert main(["user", "add", "alice", "--users", str(path)]) == 0
    out, err = capsys.readouterr()
    token = out.strip()
    assert len(token) >= 43 and "\n" not in token
    assert token not in err and "alice" in err  # the token is on stdout only, once
    text = path.read_text()
    assert token not in text and "alice" in text
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert read_users(path).who(token) == "alice"
    assert read_users(path).who(token + "x") is None

    assert main(["user", "add", "bob", "--users", str(path)]) == 0
    bob = capsys.readouterr().out.strip()
    users = read_users(path)
    assert (users.who(token), users.who(bob), users.names) == ("alice", "bob", ["alice", "bob"])


def test_user_add_refuses_a_taken_or_invalid_name_naming_the_rule(tmp_path, capsys):
    path = tmp_path / "users.txt"
    assert main(["user", "add", "alice", "--users", str(path)]) == 0
    before = path.read_text()
    capsys.readouterr()
    assert main(["user", "add", "alice", "--users", str(path)]) == 2
    assert "user 'alice' exists already" in capsys.readouterr().err
    assert main(["user", "add", "no spaces", "--users", str(path)]) == 2
    err = capsys.readouterr().err
    assert "1 to 64 characters" in err and "'no spaces'" in err
    assert path.read_text() == before
    assert main(["user", "add", "carol"]) == 2  # which file?
    assert "--users FILE" in capsys.readouterr().err


def test_user_add_help_describes_its_options_with_their_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["user", "add", "--help"])
    assert exit_.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "NAME" in out and "--users FILE" in out and "(default: AUV_PPC_USERS_FILE)" in out
    assert "printed on stdout once" in out


def test_a_damaged_users_file_names_its_line(tmp_path):
    path = tmp_path / "users.txt"
    path.write_text("# a comment\nalice " + "0" * 64 + "\nbob not-a-hash\n")
    with pytest.raises(UsersFileError, match="line 3: expected NAME and the 64 hex digits"):
        read_users(path)
    path.write_text("alice " + "0" * 64 + "\nalice " + "1" * 64 + "\n")
    with pytest.raises(UsersFileError, match="line 2: user 'alice' is named twice"):
        read_users(path)
    with pytest.raises(UsersFileError, match="no such file"):
        read_users(tmp_path / "missing")


def test_serve_with_a_damaged_users_file_is_one_line_and_exit_1(tmp_path, capsys):
    path = tmp_path / "users.txt"
    path.write_text("bob not-a-hash\n")
    assert main(["serve", "--port", "0", "--data-dir", str(tmp_path / "d"), "--users", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "line 1" in err[0], err


# --- the Guard -------------------------------------------------------------------------------


def _seen(settings: Settings, token: str | None) -> tuple[int, str | None, str | None]:
    """(status, client key, user name) of a GET /api/runs with ``token`` as its bearer."""
    import asyncio

    from starlette.requests import Request

    seen: list[tuple[str, str | None]] = []
    statuses: list[int] = []

    async def app(scope, receive, send):
        seen.append((client_key(Request(scope)), user_name(scope)))
        await send({"type": "http.response.start", "status": 204, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    async def receive():
        return {"type": "http.request", "body": b""}

    async def send(message):
        if message["type"] == "http.response.start":
            statuses.append(message["status"])

    headers = [(b"host", b"127.0.0.1")]
    if token is not None:
        headers.append((b"authorization", f"Bearer {token}".encode()))
    scope = {
        "type": "http",
        "method": "GET",
        "path": "/api/runs",
        "headers": headers,
        "client": ("10.1.2.3", 5555),
        "query_string": b"",
        "server": ("127.0.0.1", 8000),
    }
    asyncio.run(Guard(app, settings)(scope, receive, send))
    key, user = seen[0] if seen else (None, None)
    return statuses[0], key, user


def test_a_users_token_lets_them_in_and_names_them_on_open_and_closed_servers(tmp_path):
    path = tmp_path / "users.txt"
    alice = add_user(path, "alice")
    opened = Settings(users_file=path)
    assert _seen(opened, alice) == (204, "user:alice", "alice")
    assert _seen(opened, "made-up-token") == (204, "addr:10.1.2.3", None)
    closed = Settings(users_file=path, token="the-server-token", admin_token="the-admin-token")
    assert _seen(closed, alice) == (204, "user:alice", "alice")
    assert _seen(closed, "made-up-token")[0] == 401
    status, key, user = _seen(closed, "the-admin-token")
    assert status == 204 and key is not None and key.startswith("token:") and user is None


# --- a real server ---------------------------------------------------------------------------


def _users(tmp_path) -> tuple[str, str, str]:
    path = tmp_path / "users.txt"
    return str(path), add_user(path, "alice"), add_user(path, "bob")


def test_two_users_on_one_address_have_their_own_quotas_and_runs(server_factory, tmp_path):
    path, alice, bob = _users(tmp_path)
    s = server_factory(
        tmp_path / "data",
        users_file=path,
        workers=1,
        max_runs_per_client=1,
        log_level="info",
    )
    s.wait_ready()
    body = {"preset": DEMO, "overrides": {"duration": 200}, "paused": True}
    with httpx.Client(base_url=s.base, timeout=10) as http:
        a = http.post("/api/runs", json=body, headers=_bearer(alice))
        assert a.status_code == 201, a.text
        r = http.post("/api/runs", json=body, headers=_bearer(alice))
        assert r.status_code == 429 and r.json()["limit"] == "max_runs_per_client", r.text
        assert "user alice" in r.json()["detail"]
        # the same address without a token, or with one the server never issued, is another client
        anon = http.post("/api/runs", json=body, headers=JSON_HEADERS)
        assert anon.status_code == 201, anon.text
        b = http.post("/api/runs", json=body, headers=_bearer(bob))
        assert b.status_code == 201, b.text  # bob's quota is his own
        a_id, b_id, anon_id = a.json()["id"], b.json()["id"], anon.json()["id"]

        # each controls their own run with their token alone, and nobody else's
        r = http.post(f"/api/runs/{a_id}/resume", headers=_bearer(bob))
        assert r.status_code == 403 and "not started by user bob" in r.json()["detail"], r.text
        r = http.post(f"/api/runs/{anon_id}/resume", headers=_bearer(alice))
        assert r.status_code == 403, r.text
        r = http.post(f"/api/runs/{a_id}/speed", json={"speed": "max"}, headers=_bearer(alice))
        assert r.status_code == 200, r.text
        assert http.post(f"/api/runs/{a_id}/resume", headers=_bearer(alice)).status_code == 200
        assert http.delete(f"/api/runs/{b_id}", headers=_bearer(bob)).status_code in (200, 204)
        anon_control = {**JSON_HEADERS, "X-Run-Token": anon.json()["control_token"]}
        assert http.delete(f"/api/runs/{anon_id}", headers=anon_control).status_code in (200, 204)
        wait_status(http, a_id, "finished", 120)
        # a stored run stays its owner's (the database keeps who started it)
        assert http.delete(f"/api/runs/{a_id}", headers=_bearer(bob)).status_code == 403
        assert http.delete(f"/api/runs/{a_id}", headers=_bearer(alice)).status_code in (200, 204)
        assert http.get(f"/api/runs/{a_id}").status_code == 404

        # the start URL takes a user's token too, and the cookie names them
        r = http.get("/", params={"token": alice})
        assert r.status_code == 303 and "set-cookie" in r.headers
    s.stop()
    log = s.log()
    assert "GET /api/health" in log or "POST /api/runs" in log  # the access log was on
    for token in (alice, bob):
        assert token not in log


def test_a_users_study_is_theirs_to_cancel(server_factory, tmp_path):
    path, alice, bob = _users(tmp_path)
    s = server_factory(tmp_path / "data", users_file=path, workers=1, warmup=False, max_study_samples=100)
    s.wait_ready()
    spec = {
        "base": {"preset": DEMO, "set": {"duration": 100.0}},
        "axes": {"disturbance.speed": {"uniform": [0.0, 0.3]}},
        "samples": 20,
    }
    with httpx.Client(base_url=s.base, timeout=10) as http:
        r = http.post("/api/studies", json=spec, headers=_bearer(alice))
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        r = http.post(f"/api/studies/{sid}/cancel", headers=_bearer(bob))
        assert r.status_code == 403 and "not started by user bob" in r.json()["detail"], r.text
        r = http.post(f"/api/studies/{sid}/cancel", headers=JSON_HEADERS)
        assert r.status_code == 403, r.text
        r = http.post(f"/api/studies/{sid}/cancel", headers=_bearer(alice))
        assert r.status_code == 200, r.text
        wait_for(
            lambda: http.get(f"/api/studies/{sid}").json()["status"] in ("cancelled", "finished"),
            60,
            0.05,
            "the study to stop",
        )
