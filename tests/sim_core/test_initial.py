"""The Scenario's start check (sim_core.initial) against the compiled closed loop.

The check computes e(0) by interpreting the closed loop's own functions; the compiled run
computes it in row 0 and ends at t = 0 when it is outside. The two must agree on the number
and on the verdict, for every preset, option and start.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from sim_core import Scenario, Simulation
from sim_core.initial import initial_errors, outside_funnel
from sim_core.outcome import EndCause
from sim_core.presets import load_preset, preset_names, with_overrides
from sim_core.scenario import RECORDED

# same formulas in IEEE doubles; numba's atan2/tanh/exp may differ from libm's in the last
# bit, and e_psi passes through two of them: a few ulps of values of order 1-100
E_TOL = 1e-12
# examples this close to a bound could get different verdicts from those last bits
EDGE = 1e-9

starts = st.fixed_dictionaries(
    {
        "preset": st.sampled_from(preset_names()),
        "x": st.floats(-15.0, 15.0),
        "y": st.floats(-15.0, 15.0),
        "psi": st.floats(-math.pi, math.pi),
        "u": st.floats(-1.0, 1.0),
        "approach": st.sampled_from(["toward", "literal"]),
        "blend": st.sampled_from(["wrap", "literal"]),
        "wrap_error": st.booleans(),
    }
)


def _recorded(s: dict) -> Scenario:
    """The start, validated as a record (so that a start outside its funnel is kept)."""
    return with_overrides(
        load_preset(s["preset"]),
        {
            "duration": 1.0,
            "initial.eta": [s["x"], s["y"], s["psi"]],
            "initial.nu": [s["u"], 0.0, 0.0],
            "controller.options.approach": s["approach"],
            "controller.options.blend": s["blend"],
            "controller.options.wrap_error": s["wrap_error"],
        },
        context={RECORDED: True},
    )


@settings(max_examples=150)
@given(starts)
def test_the_start_check_computes_the_compiled_runs_first_row_and_gives_its_verdict(s):
    sc = _recorded(s)
    e, ebar, elow = initial_errors(sc)
    sim = Simulation(sc)
    row = sim.rows()
    for j, name in enumerate(("e_x", "e_y", "e_psi")):
        assert math.isclose(e[j], row[name][0], rel_tol=0, abs_tol=E_TOL), (name, e[j], row[name][0])
        assert ebar[j] == row[f"ebar_{name[2:]}"][0] and elow[j] == row[f"elow_{name[2:]}"][0]
    assume(all(min(abs(e[j] - ebar[j]), abs(e[j] + elow[j])) > EDGE for j in range(3)))

    refused = outside_funnel(sc) is not None
    if sc.controller.law == "ppc":
        # the run stops at t = 0 exactly when the check refuses (each ppc preset stops there)
        assert sc.stop.funnel_exit
        assert refused == (sim.done and sim.end_cause is EndCause.FUNNEL_EXIT), (e, ebar, elow, sim.reason)
    if refused and sc.controller.law == "ppc":
        with pytest.raises(ValidationError) as info:
            Scenario.model_validate(sc.model_dump())
        (err,) = info.value.errors()
        assert err["loc"] == ("initial", "eta") and err["type"] == "start_outside_funnel"
    else:
        Scenario.model_validate(sc.model_dump())  # accepted (the comparison law always is)


def test_the_comparison_law_may_start_outside_the_funnel_and_the_paper_law_may_not():
    far = {"initial.eta": [40.0, 0.0, 0.0]}
    # (51) does not use the funnel, and its runs never stop at it
    sc = with_overrides(load_preset("paper-case-1-com"), far)
    assert outside_funnel(sc) is not None
    assert not Simulation(sc).done
    # the paper's law needs its error inside the funnel for (14), whatever the stop says
    for stop in (True, False):
        with pytest.raises(ValidationError, match="e_x = 40 m is outside"):
            with_overrides(load_preset("paper-case-1"), {**far, "stop.funnel_exit": stop})


def test_a_recorded_scenario_is_read_back_even_when_its_start_is_refused_now():
    data = load_preset("paper-case-1").model_dump(mode="json")
    data["initial"]["eta"] = [40.0, 0.0, 0.0]
    with pytest.raises(ValidationError):
        Scenario.model_validate(data)
    assert Scenario.from_record(data).initial.eta == (40.0, 0.0, 0.0)
    # everything else is still checked
    data["duration"] = -1.0
    with pytest.raises(ValidationError, match="duration"):
        Scenario.from_record(data)


def test_validating_a_scenario_compiles_nothing():
    """The check runs in the web process, which never compiles: a fresh interpreter validates
    every preset and a refused start, and no compiled function has a signature after it."""
    code = """
import json, numba
from sim_core.presets import load_preset, preset_names, with_overrides
for n in preset_names():
    load_preset(n)
try:
    with_overrides(load_preset("paper-case-1"), {"initial.eta": [40, 0, 0]})
except ValueError:
    pass
import sim_core.closed_loop, sim_core.ppc, sim_core.reference, sim_core.funnel, sim_core.kinematics
mods = [sim_core.closed_loop, sim_core.ppc, sim_core.reference, sim_core.funnel, sim_core.kinematics]
fns = [f for m in mods for f in vars(m).values() if isinstance(f, numba.core.registry.CPUDispatcher)]
print(json.dumps({"dispatchers": len(fns), "compiled": [f.__name__ for f in fns if f.signatures]}))
"""
    run = [sys.executable, "-c", code]
    out = subprocess.run(run, capture_output=True, text=True, timeout=120, check=True)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["dispatchers"] >= 10  # the check's callees are among them
    assert seen["compiled"] == []
