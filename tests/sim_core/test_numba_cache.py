"""The on-disk numba cache of the compiled integrator (sim_core/_jit.py: cache=True).

Each test process uses its own, fresh cache directory, so sim_core/__pycache__ is untouched.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

RUN = ("from sim_core import Scenario, simulate; "
       "r = simulate(Scenario(duration=0.01)); print(r.status)")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "integrators.advance and integrators._record are compiled with cache=True (_jit.py) but "
    "take the model function as an argument: numba keys the cache entry on that dispatcher's "
    "identity (numba issue #6251), which is new in every process, so the cache never hits. "
    "Every process appends another ~0.6 MB entry to sim_core/__pycache__, and once the index "
    "holds ~16 entries (more rebuilt dispatchers than numba's FUNCTION_CACHE_SIZE = 128 keeps "
    "alive) every later process that simulates dies with 'ReferenceError: underlying object "
    "has vanished' while saving its entry"))
def test_second_process_reuses_the_compiled_integrator(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == "finished"
    entries = sorted(p.name for p in tmp_path.rglob("integrators.advance-*.nbc"))
    # one compiled specialisation (closed_loop, check, the same argument types) is enough
    assert len(entries) == 1, entries
