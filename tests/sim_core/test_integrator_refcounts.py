"""Reference counting per integrator step: the steppers count no more than the one function
they replaced.

Numba counts a reference up and down (two atomic operations) for every array a compiled
function is given and every array of a NamedTuple, per call, unless llvmlite's refprune pass
can remove the pair, which it rarely can in functions of the integrators' size. Split into
functions called for every attempted step with the arrays they use, the integrator took 12
to 28 more increments per step than before (below) and about 10 % more CPU time on
paper-case-1-k2000; the steppers now own their loops and take their arrays out of a Chunk
once per span.

Counted with numba's own switch NUMBA_DEBUG_NRT, which makes every increment of a reference
count print a line: a process of its own compiles the integrator afresh with it (an empty
cache: the switch is not part of the cache key), advances the linear model of
tests/sim_core/test_integrators.py with each method over [0, 1] s, then over [1, 2] s, and
counts the increments per accepted step of the second call (so set-up and compiling do not
count; h_max = 1e-3 s makes it about a thousand steps, so the call's own do not either).
ONE_FUNCTION holds the figures of the one function (main at b2f2d1a, before the split) on
these runs, which include what the linear model's right-hand side and check count per call:
a change to sim_core.linear or sim_core.models moves them.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

# increments per accepted step of the one-function advance (main at b2f2d1a); the split's
# first form took 48.6, 61.6, 56.5 and 50.8
ONE_FUNCTION = {"rk4": 36.6, "dopri": 46.6, "rosenbrock": 36.5, "bdf": 22.8}
SLACK = 0.5  # per step: the call's own counts spread over its steps, and rounding

COUNT = """
import ctypes, math
import numpy as np
from sim_core import integrators as I
from sim_core.models import MODEL_LINEAR

libc = ctypes.CDLL(None)
harmonic = np.array([[0.0, 1.0], [-1.0, 0.0]])
v = np.array([[1.0, 1.0], [1.0, -1.0]]) / math.sqrt(2.0)
stiff = v @ np.diag([-1.0, -1e4]) @ np.linalg.inv(v)
cases = {  # method, A, h0 (RK4's fixed step)
    "rk4": (I.METHOD_RK4, harmonic, 1e-3), "dopri": (I.METHOD_DOPRI, harmonic, 1e-6),
    "rosenbrock": (I.METHOD_ROS, stiff, 1e-6), "bdf": (I.METHOD_BDF, stiff, 1e-6),
}
for name, (method, a, h0) in cases.items():
    p, tab, y = np.concatenate([[2, -1.0], a.ravel()]), np.zeros(1), np.array([1.0, 0.5])
    rec_t = np.arange(0.0, 2.0 + 1e-12, 0.01)
    rec = I.RecordGrid(rec_t, np.full((len(rec_t), 2), np.nan), np.full((len(rec_t), 2), np.nan))
    run = I.start_arrays(method, h0, 2, 2)
    cfg = I.IntegratorConfig(method, 1e-7, 1e-10, h0, 1e-14, 1e-3, 0.5, 0.05, 1e-8, 20, 10**8)
    t = I.advance(I.Problem(MODEL_LINEAR, p, tab), 0.0, 1.0, y, cfg, run, rec)[1]
    steps = int(run.ist[I.I_STEPS])
    libc.fflush(None)
    print("@@ start", flush=True)
    I.advance(I.Problem(MODEL_LINEAR, p, tab), t, 2.0, y, cfg, run, rec)
    libc.fflush(None)
    print("@@ end", name, int(run.ist[I.I_STEPS]) - steps, flush=True)
"""


@pytest.fixture(scope="module")
def increments_per_step(tmp_path_factory) -> dict[str, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path_factory.mktemp("numba")), NUMBA_DEBUG_NRT="1")
    env.pop("NUMBA_DISABLE_JIT", None)
    proc = subprocess.run([sys.executable, "-c", COUNT], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    per_step, count = {}, None
    for line in proc.stdout.splitlines():
        if line == "@@ start":
            count = 0
        elif line.startswith("@@ end"):
            _, _, name, steps = line.split()
            assert count is not None and 500 < int(steps) < 5000, line
            per_step[name] = count / int(steps)
            count = None
        elif count is not None and line.startswith("*** NRT_Incref"):
            count += 1
    return per_step


@pytest.mark.slow
@pytest.mark.parametrize("method", ONE_FUNCTION)
def test_no_more_reference_counting_per_step_than_one_function(increments_per_step, method):
    assert increments_per_step[method] <= ONE_FUNCTION[method] + SLACK, increments_per_step
