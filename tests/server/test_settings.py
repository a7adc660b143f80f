"""Settings: AUV_PPC_* environment variables for every setting, the CLI's flags on top."""

from __future__ import annotations

from argparse import Namespace
from pathlib import Path

import pytest

from auv_ppc.cli import cmd_serve as serve
from auv_ppc.cli import main as cli_main
from auv_ppc.cli import settings_from_args
from server.settings import Settings


def test_every_setting_reads_its_environment_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("AUV_PPC_WORKERS", "3")
    monkeypatch.setenv("AUV_PPC_MAX_QUEUED_RUNS", "5")
    monkeypatch.setenv("AUV_PPC_MAX_CLIENTS_PER_RUN", "7")
    monkeypatch.setenv("AUV_PPC_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("AUV_PPC_PORT", "9001")
    s = Settings()
    assert (s.workers, s.max_queued_runs, s.max_clients_per_run, s.port) == (3, 5, 7, 9001)
    assert s.database_path == tmp_path / "runs.sqlite3"


def test_the_command_line_overrides_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("AUV_PPC_PORT", "9001")
    monkeypatch.setenv("AUV_PPC_HOST", "0.0.0.0")
    s = settings_from_args(Namespace(host=None, port=8123, data_dir=str(tmp_path)))
    assert (s.host, s.port, s.data_dir) == ("0.0.0.0", 8123, Path(tmp_path))


def test_defaults_are_the_documented_ones(monkeypatch):
    for k in ("AUV_PPC_HOST", "AUV_PPC_PORT"):
        monkeypatch.delenv(k, raising=False)
    s = Settings()
    assert (s.host, s.port, s.frame_rate) == ("127.0.0.1", 8000, 30.0)
    assert s.workers >= 1 and s.max_rows_per_run == 360_000


def test_invalid_settings_are_refused_before_anything_starts(monkeypatch, capsys):
    monkeypatch.setenv("AUV_PPC_WORKERS", "0")
    assert serve(Namespace(host=None, port=None, data_dir=None)) == 2
    assert "workers" in capsys.readouterr().err
    monkeypatch.delenv("AUV_PPC_WORKERS")
    # through the real CLI entry point (auv_ppc.cli main -> cmd_serve)
    assert cli_main(["serve", "--port", "70000"]) == 2
    assert "port" in capsys.readouterr().err


def test_frame_rate_must_fit_the_limit():
    with pytest.raises(ValueError, match="max_frame_rate"):
        Settings(frame_rate=200, max_frame_rate=120)


def test_the_quota_defaults_are_the_documented_ones(monkeypatch):
    for k in ("MAX_RUNS_PER_CLIENT", "PAUSE_TIMEOUT_S", "MAX_STORAGE_MB", "STORAGE_POLICY"):
        monkeypatch.delenv(f"AUV_PPC_{k}", raising=False)
    s = Settings()
    assert (s.max_runs_per_client, s.max_creations_per_minute, s.creation_burst) == (4, 30.0, 10)
    assert (s.pause_timeout_s, s.max_concurrent_exports) == (600.0, 8)
    assert (s.max_storage_mb, s.storage_policy) == (2048.0, "refuse")
    monkeypatch.setenv("AUV_PPC_STORAGE_POLICY", "retire")
    monkeypatch.setenv("AUV_PPC_PAUSE_TIMEOUT_S", "5")
    assert (Settings().storage_policy, Settings().pause_timeout_s) == ("retire", 5.0)
    with pytest.raises(ValueError, match="storage_policy"):
        Settings(storage_policy="delete-everything")
