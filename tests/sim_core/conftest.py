"""Runs that more than one test reads, computed once per session."""

from __future__ import annotations

import pytest

from sim_core import Simulation
from sim_core.presets import load_preset


@pytest.fixture(scope="session")
def case1_printed_gains_40s():
    """The Result of paper-case-1 (every printed gain, K2 = 50) over 40 s: it diverges on
    the sway mismatch at t = 24.259 s (NOTES: "fails at 24-36 s with |X_d2| -> 50").
    Tests only read it."""
    sc = load_preset("paper-case-1")
    return Simulation(sc.model_copy(update={"duration": 40.0})).run()
