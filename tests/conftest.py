"""Shared test configuration.

Numba cache isolation
---------------------
``sim_core`` compiles with ``cache=True`` (``sim_core/_jit.py``), except the integrators,
which take the model function as an argument (numba keys their cache on that function's
identity, new in every process, so caching them only grew the cache until saving failed:
numba issue #6251; ``sim_core/test_numba_cache.py`` guards it). The suite compiles into a
private cache directory that lives for one session, so it neither reads a stale cache from
the work tree nor stores its own test problems there. This must happen before numba is
imported, hence at the top of this file.

Layout
------
``tests/`` and ``tests/sim_core/`` are packages (they have ``__init__.py``): otherwise pytest
puts ``tests/`` on ``sys.path`` and ``tests/sim_core`` shadows the real ``sim_core`` (the
editable install's finder comes after the path finder), so ``import sim_core`` would give an
empty namespace package. New test directories need an ``__init__.py`` too.

Hypothesis
----------
``deadline=None`` because the first call of an njit function compiles it (seconds);
``derandomize=True`` so that a CI run is reproducible (the same examples every run). Set
``HYPOTHESIS_PROFILE=explore`` for a longer randomised search.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

_NUMBA_CACHE = tempfile.mkdtemp(prefix="auv-ppc-test-numba-")
os.environ["NUMBA_CACHE_DIR"] = _NUMBA_CACHE
if "numba" in sys.modules:  # pragma: no cover - only if a plugin imported numba first
    import numba.core.config

    numba.core.config.reload_config()

from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "default", max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "explore",
    max_examples=1000,
    deadline=None,
    derandomize=False,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def pytest_unconfigure(config):
    shutil.rmtree(_NUMBA_CACHE, ignore_errors=True)
