"""``auv-ppc study run/show/sample``, run as separate processes, as a user types them."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from auv_ppc.cli import _StudyProgress, build_parser
from tests.cli import auv_ppc

pytestmark = pytest.mark.timeout(300)

SPEC = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 5}},
    "axes": {"disturbance.speed": {"grid": [0.0, 0.4]}, "vehicle.mass_scale.0": {"uniform": [0.7, 1.3]}},
    "samples": 2,
    "seed": 5,
}


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["XDG_DATA_HOME"] = str(tmp_path_factory.mktemp("xdg"))  # the default data dir, private
    e.pop("AUV_PPC_DATA_DIR", None)
    e.pop("AUV_PPC_DASK_SCHEDULER", None)
    return e


@pytest.fixture(scope="module")
def ran(env, tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    (d / "spec.json").write_text(json.dumps(SPEC))
    proc = auv_ppc(["study", "run", "spec.json", "--out", "results.csv", "--workers", "2"], env, d)
    return proc, d


def test_study_run_prints_its_id_first_then_the_summary(ran, env):
    proc, d = ran
    assert proc.returncode == 0, proc.stderr
    sid, rest = proc.stdout.split("\n", 1)
    assert len(sid) == 12 and all(c in "0123456789abcdef" for c in sid)
    summary = json.loads(rest)
    assert summary["id"] == sid and summary["samples"] == 4 and summary["status"] == "finished"
    lo, hi = summary["fraction_held_ci95"]
    assert lo <= summary["fraction_held"] <= hi
    assert "iae_norm" in summary["kpis"]
    # plain progress lines on a pipe, the last one complete
    lines = proc.stderr.strip().splitlines()
    assert "4 / 4 samples  100 %" in lines[-1] and "\r" not in proc.stderr
    # in the default data directory
    assert (__import__("pathlib").Path(env["XDG_DATA_HOME"]) / "auv-ppc" / "studies.sqlite3").exists()


def test_results_csv_has_sample_axes_outcome_and_kpis(ran):
    _, d = ran
    rows = list(csv.DictReader((d / "results.csv").open()))
    assert [r["sample"] for r in rows] == ["0", "1", "2", "3"]
    assert list(rows[0])[:6] == [
        "sample",
        "disturbance.speed",
        "vehicle.mass_scale.0",
        "status",
        "end_cause",
        "held",
    ]
    assert "iae_norm" in rows[0] and "wall_s" in rows[0] and "max_abs_tau_u_after_1s" in rows[0]
    assert [float(r["disturbance.speed"]) for r in rows] == [0.0, 0.0, 0.4, 0.4]


def test_show_and_sample_reproduce_a_row_and_so_does_run(ran, env):
    proc, d = ran
    sid = proc.stdout.split("\n", 1)[0]
    show = auv_ppc(["study", "show", sid, "--out", "again.csv"], env, d)
    assert show.returncode == 0, show.stderr
    assert json.loads(show.stdout)["done"] == 4
    assert (d / "again.csv").read_text() == (d / "results.csv").read_text()

    row = list(csv.DictReader((d / "results.csv").open()))[3]
    sample = auv_ppc(["study", "sample", sid, "3", "--out", "run3.csv"], env, d)
    assert sample.returncode == 0, sample.stderr
    report = json.loads(sample.stdout)
    assert report["matches_stored"] is True
    assert repr(report["kpis"]["iae_norm"]) == row["iae_norm"]
    header = (d / "run3.csv").read_text().splitlines()[0]
    assert header.startswith("t,x,y,psi,") and header.endswith(",chi2,N2,sway_mismatch")

    # the same scenario by `auv-ppc run` with the values as --set: the same metrics
    cmd = report["run_command"].split()
    assert cmd[:2] == ["auv-ppc", "run"]
    run = auv_ppc(cmd[1:], env, d)
    assert run.returncode == 0, run.stderr
    metrics = json.loads(run.stdout)["metrics"]
    for k in ("iae_norm", "min_funnel_margin", "max_abs_tau_u_after_1s", "int_tau_r_sq"):
        assert metrics[k] == report["kpis"][k], k


def test_running_it_again_resumes_with_nothing_left(ran, env):
    proc, d = ran
    again = auv_ppc(["study", "run", "spec.json", "--no-progress"], env, d)
    assert again.returncode == 0, again.stderr
    assert again.stdout.split("\n", 1)[0] == proc.stdout.split("\n", 1)[0]
    assert "4 stored already" in again.stderr


@pytest.mark.parametrize(
    "spec,field",
    [
        (
            {**SPEC, "axes": {"vehicle.mass_scale.0": {"grid": [1.0, 3.0]}}},
            "axes.vehicle.mass_scale.0.grid.1: must be less",
        ),
        ({**SPEC, "axes": {"vehicle.fins": {"grid": [1]}}}, "axes.vehicle.fins.grid.0: no such field"),
        ({**SPEC, "samples": -1}, "samples: must be greater than or equal to 1"),
    ],
)
def test_a_bad_spec_exits_2_naming_the_field(env, tmp_path, spec, field):
    (tmp_path / "bad.json").write_text(json.dumps(spec))
    proc = auv_ppc(["study", "run", "bad.json"], env, tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    assert field in proc.stderr and "Traceback" not in proc.stderr


def test_study_list_and_show_without_an_id_give_the_newest(ran, env):
    # issue 22 item 12: a study could be shown only by the id its run printed
    proc, d = ran
    sid = proc.stdout.split("\n", 1)[0]
    listed = auv_ppc(["study", "list"], env, d)
    assert listed.returncode == 0, listed.stderr
    first = listed.stdout.splitlines()[0].split()
    assert first[0] == sid and "finished" in first and "4 of 4" in listed.stdout
    assert "on demo-sinusoid" in listed.stdout
    newest = auv_ppc(["study", "show"], env, d)
    assert newest.returncode == 0, newest.stderr
    assert json.loads(newest.stdout)["id"] == sid


def test_unknown_study_ids_are_refused(env, tmp_path, ran):
    for args in (["study", "show", "0123456789ab"], ["study", "sample", "0123456789ab", "0"]):
        proc = auv_ppc(args, env, tmp_path)
        assert proc.returncode == 2 and "no study with id '0123456789ab'" in proc.stderr


def test_study_delete_removes_ended_studies_and_their_server_record_and_leaves_a_running_one(env, tmp_path):
    """Issue 25 item 6: a study could be deleted over REST only."""
    from server.studies.store import ServerStore
    from studies.spec import Study
    from studies.store import StudyStore

    db = tmp_path / "studies.sqlite3"
    ended, running = (Study.model_validate({**SPEC, "seed": seed}) for seed in (11, 12))
    with StudyStore(db) as store:
        for study in (ended, running):
            store.create(study, "code")
            store.add(study.id, 0, {"disturbance.speed": 0.0}, {"held": True})
        store.set_status(ended.id, "finished")
    server = ServerStore(db)
    server.open()  # a server ran the ended one: its control token's hash is kept beside it
    server.save_control(ended.id, "digest", "client", None)
    proc = auv_ppc(
        ["study", "delete", ended.id, running.id, "0123456789ab", "--data-dir", str(tmp_path)], env, tmp_path
    )
    assert proc.returncode == 1, proc.stderr
    assert f"deleted study {ended.id} (finished)" in proc.stderr
    assert f"study {running.id} is running: cancel it first" in proc.stderr
    assert "no study with id '0123456789ab'" in proc.stderr
    with StudyStore(db) as store:
        assert store.ids() == [running.id] and store.count(running.id) == 1
        assert store.done(ended.id) == set()
    assert server.study(ended.id) is None
    listed = auv_ppc(["study", "list", "--data-dir", str(tmp_path)], env, tmp_path)
    assert listed.stdout.split()[0] == running.id, listed.stdout


def test_every_study_option_has_help_with_its_default():
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command").choices["study"]
    cmds = next(a for a in sub._actions if a.dest == "study_command").choices
    assert set(cmds) == {"run", "show", "list", "delete", "sample", "worst", "sobol", "boundary"}
    for name, p in cmds.items():
        assert p.description, name
        for action in p._actions:
            if action.dest != "help":
                assert "default" in action.help or "required" in action.help, (name, action.dest)


class _Tty:
    def __init__(self):
        self.text = ""

    def isatty(self):
        return True

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def test_the_progress_bar_redraws_in_place_on_a_terminal():
    tty = _Tty()
    bar = _StudyProgress(tty)
    bar.start(0, 3)
    for k in (1, 2, 3):
        bar.update(k, 3)
    assert tty.text.startswith("\r[") and tty.text.endswith("3 / 3 samples  100 %  wall 0.0 s\n")
    assert tty.text.count("\n") == 1


def test_the_scheduler_from_the_environment_gives_the_same_table(ran, env, tmp_path):
    from distributed import LocalCluster

    _, d = ran
    (tmp_path / "spec.json").write_text(json.dumps(SPEC))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        e = {**env, "AUV_PPC_DASK_SCHEDULER": cluster.scheduler_address, "AUV_PPC_DATA_DIR": str(tmp_path)}
        proc = auv_ppc(["study", "run", "spec.json", "--out", "results.csv"], e, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"on the Dask cluster at {cluster.scheduler_address}" in proc.stderr
    assert (tmp_path / "studies.sqlite3").exists()

    def table(path):
        rows = list(csv.DictReader(path.open()))
        return [{k: v for k, v in r.items() if "wall" not in k} for r in rows]

    assert table(tmp_path / "results.csv") == table(d / "results.csv")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_stopped_study_run_exits_130_at_once_and_resumes(env, tmp_path, sig):
    # 40 samples of 250 s (~0.2 s each on a core): stopped after the first few are stored
    spec = {"base": {"preset": "demo-sinusoid"}, "axes": {"vehicle.mass_scale.0": {"uniform": [0.9, 1.1]}}}
    (tmp_path / "spec.json").write_text(json.dumps({**spec, "samples": 40, "seed": 1}))
    args = [sys.executable, "-m", "auv_ppc", "study", "run", "spec.json", "--data-dir", "."]  # its own
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal has it
    )
    assert proc.stderr is not None
    for line in proc.stderr:  # progress lines: stop once a sample is stored
        if " / 40 samples" in line and not line.startswith("[ "):
            break
    proc.send_signal(sig)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and time.monotonic() - t0 < 10  # the workers' samples abandoned
    sid = out.split("\n", 1)[0]
    stored = int(err.split("interrupted: ")[1].split(" of 40")[0])
    assert 1 <= stored < 40
    again = auv_ppc(["study", "run", "spec.json", "--no-progress", "--data-dir", "."], env, tmp_path)
    assert again.returncode == 0 and again.stdout.startswith(sid)
    assert f"{stored} stored already" in again.stderr
    assert json.loads(again.stdout.split("\n", 1)[1])["done"] == 40
