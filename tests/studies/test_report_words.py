"""The robustness and tuning reports' words are computed from their rows by the rule they state
(issue 23, item 2), their figures draw refused samples apart (item 1) and show the
distribution of min_funnel_margin (item 5): each checked on made-up rows, changed to see the
sentences change with them. (The pipeline on real runs: tests/studies/test_report.py.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from auv_ppc import robustness
from auv_ppc.robustness import CHECK_HORIZON, PRINTED, Cell, cells, claim, draw, render, table, tuning_title
from studies.tune import TuneSpec

REFUSAL = {"status": "invalid", "end_cause": "invalid", "held": False, "reason": "outside its funnel"}


def _kpis(result: str, margin: float, cause: str) -> dict:
    if result == "refused":
        return dict(REFUSAL)
    if result == "held":
        return {
            "status": "finished",
            "end_cause": "completed",
            "held": True,
            "min_funnel_margin": margin,
            "iae_norm": 1.0,
            "max_abs_tau_r_after_1s": 10.0,
            "wall_s": 0.1,
        }
    return {
        "status": "diverged",
        "end_cause": cause,
        "held": False,
        "min_funnel_margin": -margin,
        "wall_s": 0.1,
    }


def fill(c: Cell, held: int, lost: int = 0, refused: int = 0, cause: str = "funnel_exit") -> None:
    """``c``'s rows: at each of its levels, ``held`` samples held, ``lost`` not, ``refused``
    refused; margins 0.1, 0.2... in order."""
    levels = c.study.axes[c.grid].grid if c.grid else [None]
    c.rows = []
    for level in levels:
        for j, result in enumerate(["held"] * held + ["lost"] * lost + ["refused"] * refused):
            values = {"initial.eta.0": float(j), "initial.eta.1": -float(j)}
            if c.grid:
                values[c.grid] = level
            c.rows.append((len(c.rows), values, _kpis(result, 0.1 * (j + 1), cause)))


@pytest.fixture(scope="module")
def made_up() -> list[Cell]:
    cs = cells(True, 2.0)
    for c in cs:
        c.spec_file = f"{c.base}-{c.kind}.json"
    return cs


def _text(cs: list[Cell]) -> str:
    return render(cs, {b: f"fig-{b}.png" for b in dict.fromkeys(c.base for c in cs)}, True, 2.0)


def test_the_claim_s_verdicts_follow_the_stated_rule_and_change_with_the_rows(made_up):
    for c in made_up:
        fill(c, 80)
    text = _text(made_up)
    assert "the lower bound reaches 95 % only from 73 samples run" in text  # the rule, stated
    assert "the claim holds in 48 of 48 cells, fails in 0 and is undecided in 0." in text
    assert "No base fails at any level." in text
    assert "So the claim holds here only for small perturbations" not in text  # no fixed prose
    # 40 of 40 held cannot show 95 %: every verdict undecided
    for c in made_up:
        fill(c, 40)
    text = _text(made_up)
    assert "the claim holds in 0 of 48 cells, fails in 0 and is undecided in 48." in text
    assert (
        "- **demo-circle**: by the rule, the claim holds in 0 of 12 cells, fails in 0 and is undecided in 12."
        in text
    )
    # one cell of demo-circle fails: its verdict, the least failing level, why, in the words
    (current,) = [c for c in made_up if c.base == "demo-circle" and c.kind == "current"]
    fill(current, 10, 30)
    text = "\n".join(claim(made_up))
    assert "fails in 5 and is undecided in 43." in text  # 5 speeds of that cell
    assert "at which a base fails: steady current, speed 0 m/s (demo-circle)." in text
    assert "Of the 150 samples that ran and did not hold: 150 `funnel_exit`" in text
    assert "`funnel_exit` samples" not in text  # every exit's margin is below 0 (fill's)
    for k in [k for _, _, k in current.rows if not k["held"]][:4]:
        k["min_funnel_margin"] = 0.2  # an exit the margin did not see
    assert "Of the 150 `funnel_exit` samples, 4 have a `min_funnel_margin` above 0" in "\n".join(
        claim(made_up)
    )
    fill(current, 10, 30, cause="step_underflow")
    assert "150 `step_underflow`" in "\n".join(claim(made_up))
    # refused samples: counted apart, in no fraction
    (offset,) = [c for c in made_up if c.base == "demo-sinusoid" and c.kind == "offset"]
    fill(offset, 40, 0, 7)
    text = _text(made_up)
    assert "Refused (not run, in no fraction): 7 samples (demo-sinusoid, initial offset: 7)." in text
    assert "- **demo-sinusoid**: by the rule, the claim holds in 0 of 12 cells" in text
    assert "7 samples refused (not run)." in text
    row = next(ln for ln in table([offset]) if ln.startswith("| initial offset |"))
    assert row.startswith("| initial offset | 47 | 7 | 40 / 40 | 100 % |")


def test_panel_d_draws_refused_samples_with_their_own_marker_and_legend_entry(made_up):
    mine = [c for c in made_up if c.base == "demo-sinusoid"]
    for c in mine:
        fill(c, 3)
    (offset,) = [c for c in mine if c.kind == "offset"]
    fill(offset, 3, 2, 4)
    fig = draw("demo-sinusoid", mine)
    ax = fig.axes[3]
    handles, labels = ax.get_legend_handles_labels()
    assert labels == ["held: 3", "not held: 2", "refused (not run): 4"]
    held, lost, refused = handles
    assert (held.get_marker(), lost.get_marker(), refused.get_marker()) == ("o", "x", "s")
    # the refused are the samples 5..8 of the offset cell: x(0) = 5, 6, 7, 8 (fill's)
    np.testing.assert_array_equal(refused.get_xdata(), [5.0, 6.0, 7.0, 8.0])
    np.testing.assert_array_equal(lost.get_xdata(), [3.0, 4.0])


def test_the_margins_are_drawn_as_a_distribution_per_level_and_tabled(made_up):
    mine = [c for c in made_up if c.base == "demo-sinusoid"]
    for c in mine:
        fill(c, 3, 1, 1)  # margins of those run: 0.1, 0.2, 0.3 held, -0.4 not held
    fig = draw("demo-sinusoid", mine)
    current = fig.axes[5]  # F: one curve per current speed
    steps = [ln for ln in current.get_lines() if ln.get_label().endswith("(n = 4)")]
    assert [ln.get_label() for ln in steps] == [f"{v:g} m/s (n = 4)" for v in robustness.CURRENT_SPEEDS]
    np.testing.assert_allclose(steps[0].get_xdata(), [-0.4, -0.4, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(steps[0].get_ydata(), [0.0, 0.25, 0.5, 0.75, 1.0])
    (mass,) = [c for c in mine if c.kind == "mass" and c.label == "mass +-10%"]
    row = next(ln for ln in table([mass]) if ln.startswith("| mass +-10% |"))
    assert row.endswith("| -0.325 / 0.15 | undecided |")  # q05, median of -0.4, 0.1, 0.2, 0.3


SPEC = TuneSpec.model_validate_json(
    (Path(__file__).parents[2] / "docs" / "tuning" / "tune-paper-30s.json").read_text()
)


def _case(held: bool, t_end: float = 30.0) -> dict:
    return {"held": held, "t_end": t_end, "end_cause": "completed" if held else "sway_mismatch"}


def test_the_tuning_title_says_whether_the_tuned_gains_hold_from_the_rows():
    kp = {(v, i): _case(True) for v in (PRINTED, "tuned") for i in (0, 1)}
    longer = [("paper-case-1", _case(True, CHECK_HORIZON)), ("paper-case-2", _case(True, CHECK_HORIZON))]
    title = tuning_title(SPEC, kp, longer)
    assert title == (
        f"Tuning: the gains of least input energy found hold paper-case-1 and paper-case-2 over "
        f"{CHECK_HORIZON:g} s; the cases' 500 s were not run"
    )
    longer[1] = ("paper-case-2", _case(False, 42.3))
    assert tuning_title(SPEC, kp, longer) == (
        "Tuning: the gains of least input energy found hold paper-case-1 and paper-case-2 over the "
        f"search's 30 s but not over {CHECK_HORIZON:g} s (paper-case-2 stops at 42.3 s), so not "
        "over the cases' 500 s"
    )
    kp[("tuned", 0)] = _case(False, 12.0)
    assert tuning_title(SPEC, kp, longer) == (
        "Tuning: the tuned gains do not hold paper-case-1 even over the search's 30 s"
    )
