"""The on-disk numba cache (sim_core/_jit.py) must not grow from one process to the next.

The integrators take the model function as an argument; numba keys such a function's cache
on the argument's identity, which is new in every process, so a cached integrator added an
entry per process until saving failed (numba issue #6251). They are compiled uncached; the
model functions are cached and must be reused. Each test uses its own cache directory.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

RUN = "from sim_core import Scenario, simulate; r = simulate(Scenario(duration=0.01)); print(r.status)"


@pytest.mark.slow
def test_cache_does_not_grow_across_processes(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    sizes = []
    for _ in range(3):
        proc = subprocess.run(
            [sys.executable, "-c", RUN], capture_output=True, text=True, env=env, timeout=300
        )
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == "finished"
        sizes.append(sorted(p.name for p in tmp_path.rglob("*.nbc")))
    # the model functions are cached (the first process wrote them) ...
    assert any("closed_loop" in name for name in sizes[0]), sizes[0]
    # ... the integrators are not, and later processes add nothing
    assert not any("integrators.advance" in name for name in sizes[0]), sizes[0]
    assert sizes[1] == sizes[0] and sizes[2] == sizes[0]
