"""One meaning of held (issue 23, item 1): every sample is held, not held or refused (not
run), and the fraction held is over the samples that ran, with the refused count beside it,
in the summary JSON (`study show`), REST, the dashboard's words and the robustness report's
tally alike."""

from __future__ import annotations

import json
import os
import re

import pytest

from auv_ppc.robustness import tally
from server.app import create_app
from server.studies import Final, StudyView
from studies.kpis import HELD, NOT_HELD, REFUSED, count_outcomes, outcome, summarise, wilson
from studies.store import StudyStore
from tests.cli import auv_ppc
from tests.server.conftest import KeepingClient, test_settings
from web import study_words

pytestmark = pytest.mark.timeout(300)

#: demo-sinusoid's x funnel starts at (-5, 3) m around e_x(0) = -2 m: x(0) = -2 and -1 hold
#: over 2 s, -4.99 (on the funnel's edge) stops at once (step_underflow), 4 and 5 are outside
#: the funnel and refused. 2 held of 3 run, 2 refused: 67 %, where 2 of 5 would be 40 %
SPEC = {
    "base": {"preset": "demo-sinusoid", "set": {"duration": 2}},
    "axes": {"initial.eta.0": {"grid": [-2.0, -1.0, -4.99, 4.0, 5.0]}},
    "samples": 1,
    "seed": 3,
}

OK = {"status": "finished", "end_cause": "completed", "held": True, "iae_norm": 1.0}
LOST = {"status": "diverged", "end_cause": "funnel_exit", "held": False, "iae_norm": 3.0}
REFUSAL = {"status": "invalid", "end_cause": "invalid", "held": False, "reason": "outside its funnel"}


def test_every_sample_is_held_not_held_or_refused():
    assert [outcome(k) for k in (OK, LOST, REFUSAL)] == [HELD, NOT_HELD, REFUSED]
    assert count_outcomes([OK, REFUSAL, OK, LOST]) == {HELD: 2, NOT_HELD: 1, REFUSED: 1}


def test_the_summary_counts_refused_samples_apart_from_the_fraction():
    s = summarise([OK, LOST, REFUSAL, OK])
    assert (s["samples"], s["run"], s["refused"], s["held"], s["not_held"]) == (4, 3, 1, 2, 1)
    assert s["fraction_held"] == pytest.approx(2 / 3)  # of the 3 that ran, not of all 4
    assert s["fraction_held_ci95"] == list(wilson(2, 3))
    assert s["end_causes"] == {"completed": 2, "funnel_exit": 1}  # of the runs
    assert s["kpis"]["iae_norm"]["n"] == 3
    # nothing ran: no fraction, the refused still counted
    s = summarise([REFUSAL])
    assert (s["run"], s["refused"], s["fraction_held"]) == (0, 1, None)


def _said(text: str) -> tuple[int, int, int]:
    """(held, run, refused) from the words "held in H of R samples run (...); N refused"."""
    m = re.search(
        r"held in (\d+) of (\d+) samples? run \(\d+ %; [^)]*\)(?:; (\d+) refused \(not run\))?", text
    )
    assert m is not None, text
    return int(m[1]), int(m[2]), int(m[3] or 0)


def test_study_show_rest_the_dashboard_and_the_report_give_the_same_held_fraction(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("AUV_PPC_DATA_DIR", "AUV_PPC_DASK_SCHEDULER")}
    data = tmp_path / "data"
    (tmp_path / "spec.json").write_text(json.dumps(SPEC))
    args = ["--data-dir", str(data)]
    run = auv_ppc(["study", "run", "spec.json", "--workers", "1", "--no-progress", *args], env, tmp_path)
    assert run.returncode == 0, run.stderr
    sid = run.stdout.split("\n", 1)[0]
    show = auv_ppc(["study", "show", sid, *args], env, tmp_path)
    assert show.returncode == 0, show.stderr
    shown = json.loads(show.stdout)
    assert (shown["samples"], shown["run"], shown["refused"], shown["held"], shown["not_held"]) == (
        5,
        3,
        2,
        2,
        1,
    )
    assert shown["fraction_held"] == pytest.approx(2 / 3)
    assert shown["fraction_held_ci95"] == list(wilson(2, 3))
    assert "invalid" not in shown["end_causes"]  # the refused did not run: no end cause

    # REST, on the same study database
    with KeepingClient(create_app(test_settings(data, workers=1, warmup=False))) as client:
        r = client.get(f"/api/studies/{sid}")
        assert r.status_code == 200, r.text
        view = r.json()
        table = client.get(f"/api/studies/{sid}/results").json()
    rest = view["summary"]
    for key in ("samples", "run", "refused", "held", "not_held", "fraction_held", "fraction_held_ci95"):
        assert rest[key] == shown[key], key
    assert _said(rest["text"]) == (2, 3, 2)

    # the dashboard's words: as the samples arrive (from the rows it reads), and at the end
    n_values = len(view["axes"])
    cols = table["columns"]
    samples = {
        int(row[0]): (
            dict(zip(cols[1 : 1 + n_values], row[1 : 1 + n_values])),
            dict(zip(cols[1 + n_values :], row[1 + n_values :])),
        )
        for row in table["rows"]
    }
    progress = study_words.study_progress(sid, 5, 5, samples)
    ended = study_words.study_ended(Final(sid, StudyView.model_validate(view)))
    assert _said(progress) == _said(ended) == (2, 3, 2)
    assert "67 %" in progress and "67 %" in ended

    # the robustness report's tally of the same rows
    with StudyStore(data / "studies.sqlite3") as store:
        t = tally(list(store.samples(sid)))
    assert (t["samples"], t["run"], t["refused"], t["held"]) == (5, 3, 2, 2)
    assert t["fraction"] == shown["fraction_held"] and list(t["ci"]) == shown["fraction_held_ci95"]
    assert t["causes"] == shown["end_causes"]
