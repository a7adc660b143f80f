"""``auv-ppc robustness --quick`` end to end on runs of a few simulated seconds: its specs are
Studies that `study run` takes, and every number of its tables is the study store's."""

from __future__ import annotations

import pytest

from auv_ppc.robustness import QUICK_SAMPLES, _split, cells, tally
from studies.kpis import wilson
from studies.spec import load_study
from studies.store import StudyStore
from tests.cli import quick_report

pytestmark = pytest.mark.timeout(600)

DURATION = 2.0  # s: every sample this long (the pipeline, not its numbers)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("rob")
    data = tmp_path_factory.mktemp("data")
    quick_report("robustness", DURATION, out, data)
    return out, data


def test_the_report_has_a_table_and_figure_per_base_and_lists_every_spec(report):
    out, _ = report
    text = (out / "robustness.md").read_text()
    for base in ("demo-sinusoid", "demo-circle", "demo-figure-eight", "paper-fix"):
        assert f"## {base}\n" in text
        assert (out / f"fig-{base}.png").stat().st_size > 10_000
    assert "| perturbation | samples | refused | held / run |" in text
    specs = sorted(p.name for p in (out / "specs").iterdir())
    assert len(specs) == len(cells(True, DURATION)) == 24
    for name in specs:
        assert f"(specs/{name})" in text


def test_each_spec_file_is_the_study_the_report_ran(report):
    out, data = report
    by_id = {c.study.id: c for c in cells(True, DURATION)}
    with StudyStore(data / "studies.sqlite3") as store:
        for path in (out / "specs").iterdir():
            study = load_study(path.read_text())
            assert study.id in by_id, path.name
            assert store.count(study.id) == study.n_samples  # every sample stored
            assert study.samples == QUICK_SAMPLES


def test_every_table_row_is_the_store_s_numbers(report):
    out, data = report
    lines = (out / "robustness.md").read_text().splitlines()
    rows = 0
    with StudyStore(data / "studies.sqlite3") as store:
        for c in cells(True, DURATION):
            c.rows = list(store.samples(c.study.id))
            section = lines.index(f"## {c.base}")
            for label, rs in _split(c):
                # the row under this base's heading that starts with the cell's label
                (line,) = [ln for ln in lines[section:] if ln.startswith(f"| {label} |")][:1]
                cells_ = [x.strip() for x in line.strip("|").split("|")]
                t = tally(rs)
                held = sum(1 for _, _, k in rs if k["held"])
                ran = sum(1 for _, _, k in rs if k["status"] != "invalid")
                assert cells_[1] == str(len(rs))
                assert cells_[3] == f"{held} / {ran}"
                lo, hi = wilson(held, ran)
                assert cells_[5] == f"{100 * lo:.0f} % - {100 * hi:.0f} %"
                assert t["held"] == held and t["run"] == ran
                rows += 1
    assert rows == 4 * (3 + 5 + 3 + 1)  # per base: 3 mass ranges, 5 speeds, 3 sigmas, the offsets


def test_tally_leaves_refused_samples_out_of_the_fraction():
    ok = {"status": "finished", "end_cause": "completed", "held": True}
    lost = {"status": "diverged", "end_cause": "funnel_exit", "held": False}
    refused = {"status": "invalid", "end_cause": "invalid", "held": False, "reason": "outside its funnel"}
    t = tally([(0, {}, ok), (1, {}, lost), (2, {}, refused), (3, {}, ok)])
    assert (t["samples"], t["refused"], t["run"], t["held"]) == (4, 1, 3, 2)
    assert t["fraction"] == pytest.approx(2 / 3)
    assert t["ci"] == wilson(2, 3)
    assert t["causes"] == {"completed": 2, "funnel_exit": 1}
