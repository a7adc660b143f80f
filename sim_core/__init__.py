"""sim_core: the closed loop of the paper, its integrators, scenarios, metrics and presets.

Pure numerics: no web, process or socket imports. Besides the run's API (Scenario,
Simulation, simulate, Result, COLUMNS), what code outside the package compiles or types the
way the kernels are (a benchmark's compiled loop over them): :func:`jit` (numba, cached on
disk), :func:`cache_dir` (that cache, named by the digest of sim_core's sources), and the
array types :data:`FloatArray` and :data:`IntArray`.
"""

from sim_core._jit import cache_dir, jit
from sim_core._types import FloatArray, IntArray
from sim_core.scenario import Scenario
from sim_core.simulate import COLUMNS, Result, Simulation, simulate

__all__ = [
    "COLUMNS",
    "FloatArray",
    "IntArray",
    "Result",
    "Scenario",
    "Simulation",
    "cache_dir",
    "jit",
    "simulate",
]
