"""Settings: AUV_PPC_* environment variables for every setting, the CLI's flags on top."""

from __future__ import annotations

import os
from argparse import Namespace
from pathlib import Path

import pytest

from auv_ppc.cli import cmd_serve as serve
from auv_ppc.cli import main as cli_main
from auv_ppc.cli import settings_from_args
from server.settings import Settings, cpu_quota, default_workers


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


# --- the default number of workers: CPU affinity and the cgroup's CPU quota ------------------


def _cgroup_v2(root: Path, cpu_max: dict[str, str], own: str = "/") -> Path:
    """A fake cgroup v2 mount (``cpu.max`` per directory) and /proc/self/cgroup."""
    (root / "cgroup.controllers").parent.mkdir(parents=True, exist_ok=True)
    (root / "cgroup.controllers").write_text("cpuset cpu io memory pids\n")
    for rel, text in cpu_max.items():
        d = root / rel
        d.mkdir(parents=True, exist_ok=True)
        (d / "cpu.max").write_text(text + "\n")
    proc = root.parent / "proc-self-cgroup"
    proc.write_text(f"0::{own}\n")
    return proc


def _cgroup_v1(root: Path, quota: str, period: str = "100000", own: str = "/", name: str = "cpu") -> Path:
    d = root / name / own.strip("/")
    d.mkdir(parents=True, exist_ok=True)
    (d / "cpu.cfs_quota_us").write_text(quota + "\n")
    (d / "cpu.cfs_period_us").write_text(period + "\n")
    (root / "memory").mkdir(exist_ok=True)
    proc = root.parent / "proc-self-cgroup"
    proc.write_text(f"4:memory:{own}\n1:{name}:{own}\n0::/\n")
    return proc


def test_cgroup_v2_quota_is_quota_over_period(tmp_path):
    root = tmp_path / "cg"
    proc = _cgroup_v2(root, {"": "150000 100000"})
    assert cpu_quota(root, proc) == 1.5


def test_cgroup_v2_without_a_limit_has_no_quota(tmp_path):
    root = tmp_path / "cg"
    proc = _cgroup_v2(root, {"": "max 100000"})
    assert cpu_quota(root, proc) is None
    assert cpu_quota(tmp_path / "none", tmp_path / "missing") is None  # no cgroup fs at all


def test_cgroup_v2_takes_the_smallest_limit_up_the_tree(tmp_path):
    # the process sits in /a/b (no cgroup namespace); /a allows 3 CPUs, /a/b 0.5
    root = tmp_path / "cg"
    proc = _cgroup_v2(root, {"a": "300000 100000", "a/b": "50000 100000"}, own="/a/b")
    assert cpu_quota(root, proc) == 0.5
    proc = _cgroup_v2(root, {"a/b": "max 100000"}, own="/a/b")
    assert cpu_quota(root, proc) == 3.0


def test_cgroup_v2_in_a_container_reads_the_mount_itself(tmp_path):
    # /proc/self/cgroup names a path the container's mount does not have: its root counts
    root = tmp_path / "cg"
    proc = _cgroup_v2(root, {"": "200000 100000"}, own="/system.slice/docker-abc.scope")
    assert cpu_quota(root, proc) == 2.0


@pytest.mark.parametrize("name", ["cpu", "cpu,cpuacct"])
def test_cgroup_v1_cfs_quota(tmp_path, name):
    root = tmp_path / "cg"
    proc = _cgroup_v1(root, "250000", own="/docker/abc", name=name)
    assert cpu_quota(root, proc) == 2.5
    proc = _cgroup_v1(root, "-1", own="/docker/abc", name=name)
    assert cpu_quota(root, proc) is None


def test_unreadable_cgroup_files_mean_no_quota(tmp_path):
    root = tmp_path / "cg"
    proc = _cgroup_v2(root, {"": "garbage"})
    assert cpu_quota(root, proc) is None
    proc = _cgroup_v1(tmp_path / "v1", "lots")
    assert cpu_quota(tmp_path / "v1", proc) is None


@pytest.mark.parametrize(
    ("affinity", "quota", "workers"),
    [
        (8, None, 8),  # no quota: one per CPU the process may run on
        (8, 2.0, 2),  # --cpus=2
        (8, 1.5, 1),  # rounded down: no worker beyond what the quota pays for
        (8, 0.5, 1),  # at least one
        (2, 4.0, 2),  # the affinity caps a larger quota (--cpuset-cpus=0,1 --cpus=4)
    ],
)
def test_default_workers(affinity, quota, workers):
    assert default_workers(affinity, quota) == workers


def test_the_workers_setting_defaults_to_this_process_cpus(monkeypatch):
    monkeypatch.delenv("AUV_PPC_WORKERS", raising=False)
    assert Settings().workers == default_workers() <= len(os.sched_getaffinity(0))
