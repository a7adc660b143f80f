"""The ``auv-ppc`` command, run as a separate process (auv_ppc/cli.py)."""

from __future__ import annotations

import argparse
import csv
import importlib.util
import io
import json
import os

import pytest

from auv_ppc.cli import _Progress, build_parser, main, preset_title
from sim_core.presets import list_presets, load_preset, preset_names
from sim_core.scenario import Scenario
from tests.cli import auv_ppc
from tests.server.conftest import ROOT

HEADER = (
    "t,x,y,psi,u,v,r,x_d,y_d,psi_d,psi_alpha,e_x,e_y,e_psi,ebar_x,elow_x,ebar_y,elow_y,"
    "ebar_psi,elow_psi,tau_u,tau_r,theta_hat,m11_hat,m22_hat,m33_hat,lambda2,chi2,N2,sway_mismatch"
)


@pytest.fixture(scope="module")
def cli_env():
    # the session's numba cache (tests/conftest.py: private to this test run), which the CLI
    # processes load instead of compiling it all again (40 s of CI's budget);
    # tests/sim_core/test_numba_cache.py is the test of a fresh cache
    return dict(os.environ)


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
    meta = [line for line in lines if line.startswith("#")]  # commented metadata first
    assert lines[: len(meta)] == meta and meta[0].startswith("# scenario: ")
    lines = lines[len(meta) :]
    assert lines[0] == HEADER
    rows = list(csv.reader(lines[1:]))
    assert len(rows) == 201  # 2 s at the preset's 100 Hz, both ends included
    assert all(len(r) == len(HEADER.split(",")) for r in rows)  # 30: sway_mismatch last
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


# --- --help -------------------------------------------------------------------------------------

#: every option of every command, as a user types it
OPTIONS = {
    "presets": ["NAME", "--json"],
    "run": ["--preset", "--scenario", "--law", "--duration", "--set", "--out", "--progress", "--no-progress"],
    "reproduce": ["--out-dir", "--quick", "--workers", "--scheduler", "--data-dir", "--duration"],
    "robustness": ["--out-dir", "--quick", "--workers", "--scheduler", "--data-dir", "--duration"],
    "serve": ["--host", "--port", "--data-dir", "--log-level", "--demo-mode"],
    # their outputs: tests/auv_ppc/test_cli_runs.py
    "runs": ["list", "show", "delete", "rename"],
    "health": ["--host", "--port", "--url", "--timeout"],
    # its subcommand's options and what it does: tests/server/test_users.py
    "user": ["add"],
    # its subcommands' options: tests/studies/test_cli_study.py
    "study": ["run", "show", "list", "delete", "sample", "sobol", "boundary"],
    "tune": ["SPEC.json", "--trials", "--out", "--workers", "--progress", "--no-progress"],
    # their refusals and outputs: tests/server/test_share.py
    "animate": [
        "RUN_ID",
        "--run",
        "--preset",
        "--scenario",
        "--set",
        "--compare",
        "--out",
        "--from",
        "--to",
        "--fps",
        "--speed",
        "--size",
        "--format",
        "--data-dir",
    ],
    # animate's older name (an alias: the same parser)
    "video": ["RUN_ID", "--out", "--from", "--to", "--fps", "--speed", "--size", "--format", "--data-dir"],
    "replay-html": ["RUN_ID", "--out", "--fps", "--data-dir"],
}


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def test_top_level_help_lists_every_command_and_examples(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for command in OPTIONS:
        if command != "video":  # an alias of animate, not shown again
            assert f"auv-ppc {command}" in out, command  # an example of each
    assert "examples:" in out and "COMMAND --help" in out


@pytest.mark.parametrize("command", list(OPTIONS))
def test_each_command_help_describes_every_option_with_its_default(command, capsys):
    assert set(_subparsers(build_parser())) == set(OPTIONS)
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for option in OPTIONS[command]:
        assert option in out, option
    sub = _subparsers(build_parser())[command]
    assert sub.description, command
    for action in sub._actions:
        if action.dest == "help":
            continue
        assert action.help, action.dest
        # every option says what happens without it (or that it, or its alternative, is needed)
        assert "default" in action.help or "required" in action.help, action.dest
    if command == "reproduce":
        assert "(default: docs/reproduction)" in " ".join(out.split())


# --- presets ------------------------------------------------------------------------------------


def test_presets_lists_one_line_per_preset_within_120_columns(cli_env, tmp_path):
    proc = auv_ppc(["presets"], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    presets = list_presets()
    assert len(lines) == len(presets)
    for line, p in zip(lines, presets, strict=True):
        assert len(line) <= 120, line
        name, law, duration, unit, *title = line.split()
        assert (name, law, float(duration), unit) == (p["name"], p["law"], p["duration"], "s")
        title_text = " ".join(title)
        first_words = " ".join(str(p["description"]).split()[:3])
        assert title_text.startswith(first_words), line


def test_every_preset_line_says_what_sets_it_apart_and_no_reference_is_left_unexplained(cli_env, tmp_path):
    # issue 22 item 16: paper-case-1 and paper-case-1-k2000 were cut to the same text, and
    # "(NOTES 10)" named a file no user has
    proc = auv_ppc(["presets"], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    titles = {line.split(None, 4)[4]: line.split()[0] for line in proc.stdout.splitlines()}
    assert len(titles) == len(list_presets()), "two presets share a title"
    for p in list_presets():
        assert "NOTES" not in str(p["description"]), p["name"]  # docs/paper-notes.md is named instead


def test_the_paper_presets_are_what_their_script_writes(tmp_path, monkeypatch):
    """sim_core/presets/paper-*.json are generated: an edit by hand would be lost at the
    next regeneration, so the files must equal the script's output."""
    script = ROOT / "scripts" / "make_paper_presets.py"
    spec = importlib.util.spec_from_file_location("make_paper_presets", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "OUT", tmp_path)
    mod.main()
    written = sorted(tmp_path.glob("*.json"))
    assert len(written) == 8
    for f in written:
        assert f.read_text() == (ROOT / "sim_core" / "presets" / f.name).read_text(), f.name


def test_preset_title_is_the_first_sentence_cut_at_a_word():
    assert preset_title("One sentence. Another one.", 80) == "One sentence."
    assert preset_title("Version 1.1 is out. More.", 80) == "Version 1.1 is out."  # not at "1."
    long = "Paper, Case 1: trajectory (48), disturbance (49) " + "and more words " * 10 + "end."
    cut = preset_title(long, 60)
    assert len(cut) <= 60 and cut.endswith("...")
    assert long.startswith(cut[:-3]) and not cut[:-3].endswith(" ")
    # a long aside goes before any word is cut
    aside = "Demo: a circle (with a long aside of details in it) in a current."
    assert preset_title(aside, 40) == "Demo: a circle in a current."


def test_presets_name_shows_the_whole_description_wrapped_and_the_settings(cli_env, tmp_path):
    name = "paper-case-1-k2000"
    sc = load_preset(name)
    proc = auv_ppc(["presets", name], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"{name}: ppc") and "500 s" in lines[0]
    paragraph = lines[2 : lines.index("", 2)]
    assert " ".join(paragraph) == " ".join(sc.description.split())  # all of it
    assert all(len(line) <= 88 for line in lines), lines
    out = " ".join(proc.stdout.split())
    for setting in ("gains.K2=2000", "gains.delta=0.02", "duration 500", "eta=[-2,2,0]"):
        assert setting in out, setting
    assert f"auv-ppc run --preset {name}" in out


def test_presets_name_json_is_the_full_scenario(cli_env, tmp_path):
    proc = auv_ppc(["presets", "demo-circle", "--json"], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert Scenario.model_validate_json(proc.stdout) == load_preset("demo-circle")


def test_presets_json_list_is_unchanged(cli_env, tmp_path):
    proc = auv_ppc(["presets", "--json"], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == list_presets()


def test_an_unknown_preset_exits_2_naming_every_valid_one(cli_env, tmp_path):
    proc = auv_ppc(["presets", "paper-case-9"], cli_env, tmp_path)
    assert proc.returncode == 2
    assert proc.stdout == "" and "Traceback" not in proc.stderr
    assert "no preset named 'paper-case-9'" in proc.stderr
    listed = [line.strip() for line in proc.stderr.splitlines()[1:]]
    assert listed == preset_names()


# --- run --progress -----------------------------------------------------------------------------


def test_run_without_a_terminal_writes_no_progress(run_2s):
    proc, _ = run_2s
    assert proc.returncode == 0 and proc.stderr == ""


def test_run_progress_goes_to_stderr_and_stdout_stays_json(cli_env, tmp_path):
    proc = auv_ppc(["run", "--preset", "demo-sinusoid", "--duration", "5", "--progress"], cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "finished"
    lines = proc.stderr.splitlines()
    assert "t = 0.0 / 5 s" in lines[0] and "loading" in lines[0]
    assert "t = 5.0 / 5 s" in lines[-1] and "100 %" in lines[-1] and "finished" in lines[-1]
    assert all("wall" in line for line in lines)
    assert 2 <= len(lines) <= 11  # one line per tenth of the run, not per chunk, off a terminal


def test_run_no_progress_writes_none_even_when_asked_before(cli_env, tmp_path):
    args = ["run", "--preset", "demo-sinusoid", "--duration", "2", "--progress", "--no-progress"]
    proc = auv_ppc(args, cli_env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert json.loads(proc.stdout)["status"] == "finished"


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_redraws_one_line_and_ends_it():
    term = _Terminal()
    bar = _Progress(10.0, enabled=True, stream=term)
    bar.start()
    bar.update(5.0)
    bar.close(10.0, "finished")
    text = term.getvalue()
    assert text.count("\n") == 1 and text.endswith("finished\n")
    assert text.startswith("\r") and "t = 0.0 / 10 s" in text
    assert text.rsplit("\r", 1)[1].startswith("[##########] t = 10.0 / 10 s  100 %")


def test_progress_disabled_writes_nothing():
    term = _Terminal()
    bar = _Progress(10.0, enabled=False, stream=term)
    bar.start()
    bar.update(5.0)
    bar.close(10.0, "finished")
    assert term.getvalue() == ""


def test_serve_freezes_its_heap_once_the_workers_are_ready(monkeypatch, capsys):
    """A full collection of the started server (server.heap) scanned its 237,000 objects (imports, app,
    services, dashboard) every time, 64-340 ms of a blocked event loop each (measured in a
    serve process under load). Once the workers are ready they are moved to the collector's
    permanent generation, so a full collection scans only what came after."""
    import gc
    from types import SimpleNamespace

    from auv_ppc import cli

    class Held:  # an object of the started server's heap
        pass

    made = Held()
    assert gc.is_tracked(made)
    health = SimpleNamespace(workers=SimpleNamespace(ready=2, size=2, ready_after_s=1.0))
    before = gc.get_freeze_count()
    try:
        cli._announce_ready(health)  # type: ignore[arg-type]
        assert "workers ready (2 of 2) after 1.0 s" in capsys.readouterr().err
        assert gc.get_freeze_count() > before
        assert not any(o is made for o in gc.get_objects())  # frozen: outside every generation
    finally:
        gc.unfreeze()
    assert any(o is made for o in gc.get_objects())
