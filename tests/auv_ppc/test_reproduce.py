"""``auv-ppc reproduce`` as studies, end to end on runs of a few simulated seconds: the report's
tables are the stored KPIs, its specs are Studies, and a second run reuses the stored samples."""

from __future__ import annotations

import json
import os

import pytest

from auv_ppc.reproduce import all_groups
from studies.spec import load_study
from studies.store import StudyStore
from tests.cli import auv_ppc, quick_report

pytestmark = pytest.mark.timeout(600)

DURATION = 2.0  # s: every run of the report this long (the pipeline, not its numbers)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    data = tmp_path_factory.mktemp("data")
    proc = quick_report("reproduce", DURATION, out, data)
    return out, data, proc


def _row(text: str, key: str) -> list[str]:
    (line,) = [ln for ln in text.splitlines() if ln.startswith(f"| {key} |")][:1]
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_report_has_its_tables_figures_and_one_spec_per_study(report):
    out, _, proc = report
    text = (out / "reproduction.md").read_text()
    assert "## Table 1, side by side" in text and "#### Case 2, as printed" in text
    assert "## Study: which comparison-law K1 matches the paper's tau_com row" in text
    assert f"Quick mode: runs of {DURATION:g} s" in text
    for case in ("1", "2"):
        for variant in ("printed", "k2000"):
            assert (out / f"fig-case{case}-{variant}.png").stat().st_size > 10_000
    groups = all_groups(DURATION)
    specs = sorted(p.name for p in (out / "specs").iterdir())
    assert specs == sorted(f"{g.name}.json" for g in groups)
    assert "59 runs stored" in proc.stdout  # every run of the report is a study sample


def test_each_spec_file_is_a_study_that_holds_the_runs_of_the_report(report):
    out, _, _ = report
    by_name = {g.name: g for g in all_groups(DURATION)}
    for path in (out / "specs").iterdir():
        study = load_study(path.read_text())
        g = by_name[path.stem]
        assert study.id == g.study.id  # the file is the very study the report ran
        assert study.n_samples == len(g.jobs)


def test_the_tables_numbers_are_the_stored_kpis(report):
    out, data, _ = report
    text = (out / "reproduction.md").read_text()
    checked = 0
    with StudyStore(data / "studies.sqlite3") as store:
        for g in all_groups(DURATION):
            stored = {i: k for i, _, k in store.samples(g.study.id)}
            assert set(stored) == set(range(g.study.n_samples))
            for j in g.jobs:
                kp = stored[j.index]
                cells = _row(text, j.key)
                assert cells[1] == kp["status"]
                assert cells[2] == f"{kp['t_end']:.2f}"
                assert cells[6] == ("never" if kp["iae_norm"] is None else f"{kp['iae_norm']:.2f}")
                assert cells[9] == f"`{j.command(DURATION)}`"
                checked += 1
    assert checked == 59


def test_a_second_run_reuses_the_stored_samples_and_writes_the_same_report(report, tmp_path):
    out, data, _ = report
    env = {k: v for k, v in os.environ.items() if k != "AUV_PPC_DASK_SCHEDULER"}
    args = ["reproduce", "--quick", "--duration", str(DURATION), "--out-dir", str(tmp_path)]
    proc = auv_ppc([*args, "--data-dir", str(data), "--workers", "1"], env, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "] c1-ppc-printed:" not in proc.stdout  # nothing ran again: every sample was stored
    assert (tmp_path / "reproduction.md").read_text() == (out / "reproduction.md").read_text()
    a = json.loads((out / "specs" / "study-c1-K2.json").read_text())
    assert a == json.loads((tmp_path / "specs" / "study-c1-K2.json").read_text())
