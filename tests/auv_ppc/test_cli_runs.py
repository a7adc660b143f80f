"""``auv-ppc runs list|show|delete`` and ``study list`` / ``study show`` without an id, on a
data directory a real run service wrote (issue 22 item 12: runs could not be managed)."""

from __future__ import annotations

import json
import os

import pytest

from server.app import create_app
from tests.cli import auv_ppc
from tests.server.conftest import KeepingClient, start, test_settings, wait_for, wait_ready, wait_status

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def cli_env():
    return dict(os.environ)  # these commands read the database; they simulate nothing


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A data directory with three ended runs (one changed mid-run) and one live one."""
    data = tmp_path_factory.mktemp("runs-data")
    with KeepingClient(create_app(test_settings(data))) as c:
        wait_ready(c)
        plain = wait_status(c, start(c, overrides={"duration": 5}, speed="max")["id"], "finished")
        changed = start(c, preset="demo-circle", overrides={"duration": 20}, speed=1)
        wait_for(lambda: c.get(f"/api/runs/{changed['id']}").json()["status"] == "running")
        assert c.post(f"/api/runs/{changed['id']}/gains", json={"K2": 500}).status_code == 200
        assert c.post(f"/api/runs/{changed['id']}/speed", json={"speed": "max"}).status_code == 200
        changed = wait_status(c, changed["id"], "finished")
        third = wait_status(c, start(c, overrides={"duration": 4}, speed="max")["id"], "finished")
        live = start(c, overrides={"duration": 600}, speed=1, paused=True)
        wait_for(lambda: c.get(f"/api/runs/{live['id']}").json()["status"] == "paused")
        yield data, {"plain": plain, "changed": changed, "third": third, "live": live}
        c.delete(f"/api/runs/{live['id']}")


def test_runs_list_shows_the_newest_first_with_status_scenario_and_mid_run_changes(stored, cli_env, tmp_path):
    data, runs = stored
    proc = auv_ppc(["runs", "list", "--data-dir", str(data)], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    ids = [line.split()[0] for line in lines]
    assert ids[:4] == [runs[k]["id"] for k in ("live", "third", "changed", "plain")]
    changed = lines[ids.index(runs["changed"]["id"])]
    assert "finished at 20.0 s" in changed and "demo-circle, modified: duration = 20" in changed
    assert "(1 gain change(s) mid-run)" in changed
    assert "4 run(s) stored" in proc.stderr
    proc = auv_ppc(["runs", "list", "--limit", "1", "--data-dir", str(data)], cli_env, tmp_path)
    assert len(proc.stdout.splitlines()) == 1 and "the newest 1 listed" in proc.stderr


def test_runs_show_gives_one_record_or_the_newest(stored, cli_env, tmp_path):
    data, runs = stored
    proc = auv_ppc(["runs", "show", runs["changed"]["id"], "--data-dir", str(data)], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    assert record["id"] == runs["changed"]["id"] and record["status"] == "finished"
    assert [e["type"] for e in record["events"]] == ["set_gains", "speed"]
    assert "control_hash" not in record and record["metrics"]["min_funnel_margin"] is not None
    newest = json.loads(auv_ppc(["runs", "show", "--data-dir", str(data)], cli_env, tmp_path).stdout)
    assert newest["id"] == runs["live"]["id"]
    proc = auv_ppc(["runs", "show", "nope", "--data-dir", str(data)], cli_env, tmp_path)
    assert proc.returncode == 2 and "no run with id 'nope'" in proc.stderr


def test_runs_delete_deletes_ended_runs_only(stored, cli_env, tmp_path):
    data, runs = stored
    third, live = runs["third"]["id"], runs["live"]["id"]
    proc = auv_ppc(["runs", "delete", third, live, "nope", "--data-dir", str(data)], cli_env, tmp_path)
    assert proc.returncode == 1
    assert f"deleted run {third} (finished)" in proc.stderr
    assert f"run {live} is paused: stop it first" in proc.stderr and "no run with id 'nope'" in proc.stderr
    ids = [
        line.split()[0]
        for line in auv_ppc(["runs", "list", "--data-dir", str(data)], cli_env, tmp_path).stdout.splitlines()
    ]
    assert third not in ids and live in ids


def test_runs_on_a_directory_without_a_database_says_so(cli_env, tmp_path):
    proc = auv_ppc(["runs", "list", "--data-dir", str(tmp_path / "empty")], cli_env, tmp_path)
    assert proc.returncode == 2 and "no run database at" in proc.stderr
    assert not (tmp_path / "empty").exists()  # nothing made
