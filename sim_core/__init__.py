"""sim_core: the closed loop of the paper, its integrators, scenarios, metrics and presets.

Pure numerics: no web, process or socket imports.
"""

from sim_core.scenario import Scenario
from sim_core.simulate import COLUMNS, Result, Simulation, simulate

__all__ = ["COLUMNS", "Result", "Scenario", "Simulation", "simulate"]
