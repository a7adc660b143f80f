"""Gain tuning: a seeded search is deterministic, finds the feasible point a small problem is
known to have, and its best gains run as a Scenario."""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest
from pydantic import ValidationError

from studies.tune import TuneSpec, best_scenario, tune

pytestmark = pytest.mark.timeout(300)

#: demo-sinusoid over 10 s, K2 and the yaw gain K1_psi around the preset's (50, 0.15), which
#: hold with |tau_u| after 1 s near 150 N: the box is known to hold a feasible point
SMALL = {
    "scenarios": [{"preset": "demo-sinusoid", "set": {"duration": 10}}],
    "params": {
        "controller.gains.K2": {"low": 20, "high": 100, "log": True},
        "controller.gains.K1.2": {"low": 0.1, "high": 0.3},
    },
    "objective": "iae_norm",
    "limits": {"tau_u": 1000, "tau_r": 1000},
    "trials": 6,
    "seed": 4,
}


def test_a_seeded_search_is_deterministic_and_finds_a_feasible_point():
    spec = TuneSpec.model_validate(SMALL)
    seen = []
    first = tune(spec, on_trial=lambda *a: seen.append(a))
    again = tune(spec)
    assert first == again  # the same trials, parameters and objectives, bit for bit
    assert len(first["trials"]) == 6 and [a[0] for a in seen] == list(range(6))
    best = first["best"]
    assert best is not None and best["feasible"]
    assert best["objective"] == min(t["objective"] for t in first["trials"] if t["feasible"])
    assert 20 <= best["params"]["controller.gains.K2"] <= 100
    other = tune(TuneSpec.model_validate({**SMALL, "seed": 5}))
    assert other["trials"][0]["params"] != first["trials"][0]["params"]  # the seed matters


def test_limits_no_trial_can_meet_leave_no_best():
    spec = TuneSpec.model_validate({**SMALL, "limits": {"tau_u": 1.0}, "trials": 2})  # tau_r free
    result = tune(spec)
    assert result["best"] is None
    assert all(t["constraints"]["tau_u_excess"] > 0 for t in result["trials"])  # |tau_u| over 1 N
    assert set(result["trials"][0]["constraints"]) == {"not_held", "tau_u_excess"}
    # issue 22 item 14: each infeasible trial says which constraint failed and by how much
    for t in result["trials"]:
        excess = t["constraints"]["tau_u_excess"]
        assert t["why"] == (
            f"|tau_u| after 1 s peaked at {1.0 + excess:,.0f} N, {excess:,.0f} over its 1 N limit"
        )


def test_why_infeasible_names_each_failed_constraint():
    from studies.tune import Limits, why_infeasible

    kpis = [{"held": False, "end_cause": "sway_mismatch"}, {"held": True, "end_cause": "completed"}]
    cons = {"not_held": 1.0, "tau_u_excess": -5.0, "tau_r_excess": 3710.0}
    assert why_infeasible(cons, kpis, Limits(tau_u=2000, tau_r=500)) == (
        "funnels held on 1 of 2 scenario(s) (not held: sway_mismatch); "
        "|tau_r| after 1 s peaked at 4,210 N m, 3,710 over its 500 N m limit"
    )
    assert why_infeasible({"not_held": 0.0, "tau_u_excess": -1.0}, kpis[1:], Limits(tau_u=2000)) is None


def test_the_best_gains_are_a_scenario_auv_ppc_run_reproduces(tmp_path):
    (tmp_path / "spec.json").write_text(json.dumps(SMALL))
    proc = subprocess.run(
        [sys.executable, "-m", "auv_ppc", "tune", "spec.json", "--trials", "3", "--out", "best.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["trials"] == 3 and report["best"]["feasible"]
    assert proc.stderr.count("trial ") == 3
    run = subprocess.run(
        [sys.executable, "-m", "auv_ppc", "run", "--scenario", "best.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=240,
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["status"] == "finished"
    assert out["metrics"]["iae_norm"] == report["best"]["objective"]  # one scenario: its iae_norm
    sc = json.loads((tmp_path / "best.json").read_text())
    assert sc["controller"]["gains"]["K2"] == report["best"]["params"]["controller.gains.K2"]
    assert sc["name"] == "tuned-demo-sinusoid" and "Tuned by `auv-ppc tune`" in sc["description"]


@pytest.mark.parametrize(
    "change,loc",
    [
        (
            {"params": {"controller.gains.K2": {"low": -5, "high": 10}}},
            ("params", "controller.gains.K2", "low"),
        ),
        (
            {"params": {"controller.gains.K9": {"low": 1, "high": 10}}},
            ("params", "controller.gains.K9", "low"),
        ),
        ({"params": {"controller.gains.K2": {"low": 10, "high": 1}}}, ("params", "controller.gains.K2")),
        ({"scenarios": [{"preset": "nope"}]}, ("scenarios", 0, "preset")),
        ({"objective": "fun"}, ("objective",)),
    ],
)
def test_a_bad_tuning_spec_is_refused_naming_the_field(change, loc):
    with pytest.raises(ValidationError) as exc:
        TuneSpec.model_validate({**SMALL, **change})
    assert any(tuple(e["loc"][: len(loc)]) == loc for e in exc.value.errors()), exc.value.errors()


def test_best_scenario_names_its_gains():
    spec = TuneSpec.model_validate(SMALL)
    sc = best_scenario(spec, {"controller.gains.K2": 42.0, "controller.gains.K1.2": 0.2}, 12.5)
    assert sc.controller.gains.K2 == 42.0 and sc.controller.gains.K1[2] == 0.2
    assert "controller.gains.K2 = 42" in sc.description and sc.duration == 10


def test_the_documented_tune_example_finds_feasible_gains_and_says_why_others_fail():
    # issue 22 item 14: the example's tau_r limit of 500 N m was below what its paper presets
    # need (about 22,000 N m), so its 40 trials ended in "no trial was feasible"
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "studies.md").read_text()
    section = text.split("### Tuning (`auv-ppc tune`)", 1)[1]
    example = json.loads(re.search(r"```json\n(.*?)```", section, re.S).group(1))
    result = tune(TuneSpec.model_validate({**example, "trials": 8}))  # its first 8 trials
    assert result["best"] is not None
    reasons = [t["why"] for t in result["trials"] if not t["feasible"]]
    assert reasons and all("over its 30 N m limit" in r or "over its 250 N limit" in r for r in reasons)


# --- a gate's turns (issue 25 item 4: a server's tunes share the study workers) ----------------


class OneTurn:
    """A :class:`studies.engines.Gate` of one turn that records what it was asked."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.held = 0  # turns held now (0 or 1)
        self.granted = 0
        self.released: list[float] = []  # each turn's held_s, as given back
        self.misreleased = 0  # turns given back that were not held

    def acquire(self, wait: bool, stopped) -> bool:
        with self.cond:
            while self.held:
                if not wait:
                    return False
                self.cond.wait(10)
            self.held += 1
            self.granted += 1
            return True

    def release(self, held_s: float) -> None:
        with self.cond:
            if not self.held:
                self.misreleased += 1
            self.held = max(0, self.held - 1)
            self.released.append(held_s)
            self.cond.notify_all()


#: SMALL with two scenarios a trial, so a trial asks for a turn twice
TWO = {
    **SMALL,
    "scenarios": [
        {"preset": "demo-sinusoid", "set": {"duration": 10}},
        {"preset": "demo-sinusoid", "set": {"duration": 5}},
    ],
    "trials": 3,
}


def test_with_a_gate_each_scenario_runs_in_a_turn_and_the_search_is_the_same(monkeypatch):
    import studies.tune as tune_module

    spec = TuneSpec.model_validate(TWO)
    plain = tune(spec)

    # here (no pool): each scenario is simulated while its turn is held, then given back
    gate = OneTurn()
    held_when_run: list[int] = []
    evaluate = tune_module._evaluate

    def recording(scenario_json: str):
        held_when_run.append(gate.held)
        return evaluate(scenario_json)

    monkeypatch.setattr(tune_module, "_evaluate", recording)
    assert tune(spec, gate=gate) == plain  # the same trials, parameters and objectives
    assert held_when_run == [1] * 6 and gate.granted == 6 and gate.held == 0
    assert len(gate.released) == 6 and all(s >= 0 for s in gate.released) and not gate.misreleased
    monkeypatch.undo()

    # on a pool of two workers and a gate of one turn: one scenario at a time, each in a turn
    gate = OneTurn()
    assert tune(spec, workers=2, gate=gate) == plain
    assert gate.granted == 6 and gate.held == 0 and not gate.misreleased
    assert len(gate.released) == 6 and all(s >= 0 for s in gate.released)
