"""The ``auv-ppc`` command, run as a separate process (auv_ppc/cli.py)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

HEADER = (
    "t,x,y,psi,u,v,r,x_d,y_d,psi_d,psi_alpha,e_x,e_y,e_psi,ebar_x,elow_x,ebar_y,elow_y,"
    "ebar_psi,elow_psi,tau_u,tau_r,theta_hat,m11_hat,m22_hat,m33_hat,lambda2,chi2,N2"
)


@pytest.fixture(scope="module")
def cli_env(tmp_path_factory):
    # the CLI processes share one numba cache of their own (see tests/conftest.py)
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(tmp_path_factory.mktemp("cli-numba-cache"))
    return env


def auv_ppc(args, env, cwd):
    return subprocess.run(
        [sys.executable, "-m", "auv_ppc", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


@pytest.fixture(scope="module")
def run_2s(cli_env, tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("cli-run")
    out = out_dir / "file.csv"
    proc = auv_ppc(
        ["run", "--preset", "paper-case-1", "--duration", "2", "--out", str(out)], cli_env, out_dir
    )
    return proc, out


def test_run_prints_status_and_metrics_as_json(run_2s):
    proc, _ = run_2s
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["scenario"] == "paper-case-1"
    assert report["status"] == "finished" and report["reason"] is None
    assert report["t_end"] == 2.0
    m = report["metrics"]
    assert m["t_recorded"] == 2.0
    for key in ("iae_norm", "max_abs_tau_u", "min_funnel_margin", "final_e_x"):
        assert isinstance(m[key], float)
    assert 0.0 < m["min_funnel_margin"] <= 0.5  # inside the funnel all along
    assert report["stats"]["steps"] > 0


def test_run_writes_the_documented_csv(run_2s):
    proc, out = run_2s
    assert proc.returncode == 0, proc.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == HEADER
    rows = list(csv.reader(lines[1:]))
    assert len(rows) == 201  # 2 s at the preset's 100 Hz, both ends included
    assert all(len(r) == 29 for r in rows)
    assert float(rows[0][0]) == 0.0 and float(rows[-1][0]) == 2.0
    # row 0 is the initial state of Section 4.1: eta(0) = (-2, 2, 0)
    assert [float(x) for x in rows[0][1:4]] == [-2.0, 2.0, 0.0]


@pytest.mark.parametrize(
    "setting,field,bound",
    [
        ("controller.gains.K2=-1", "controller.gains.K2", "greater than 0"),
        ("integrator.rtol=1", "integrator.rtol", "less than or equal to 0.01"),
    ],
)
def test_bad_set_value_fails_naming_the_field(cli_env, tmp_path, setting, field, bound):
    proc = auv_ppc(["run", "--preset", "paper-case-1", "--set", setting], cli_env, tmp_path)
    assert proc.returncode != 0
    assert proc.stdout == ""
    assert field in proc.stderr and bound in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_set_path_fails_naming_it(cli_env, tmp_path):
    proc = auv_ppc(["run", "--preset", "paper-case-1", "--set", "controller.gains.K9=1"], cli_env, tmp_path)
    assert proc.returncode != 0
    assert "controller.gains.K9: no such field" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_preset_fails_listing_the_known_ones(cli_env, tmp_path):
    proc = auv_ppc(["run", "--preset", "paper-case-9"], cli_env, tmp_path)
    assert proc.returncode != 0
    assert "paper-case-9" in proc.stderr and "paper-case-1" in proc.stderr
