"""Shared test configuration.

Numba cache isolation
---------------------
``sim_core`` compiles everything with ``cache=True`` (``sim_core/_jit.py``;
``sim_core/test_numba_cache.py`` checks that the cache is reused and does not grow). The
suite compiles into a private cache directory that lives for one session, so it neither
reads a user's cache nor leaves its own behind. This must happen before numba is imported,
hence at the top of this file. When the session runs tests beyond ``tests/sim_core`` (the
service's workers, the CLI's processes), this process compiles the cache once before the
first test, so that the workers, started with a deadline, load it instead of compiling it
two at a time on two cores.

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

import pytest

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


def pytest_collection_finish(session):
    if any("sim_core" not in item.nodeid.split("/")[:2] for item in session.items):
        from sim_core.simulate import warm_up

        warm_up()


def pytest_unconfigure(config):
    shutil.rmtree(_NUMBA_CACHE, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """The browser tests in one xdist group (``--dist loadgroup``, pyproject's addopts): one
    test process drives chromium at a time, the other takes the rest, so two software-GL
    browsers never share the two cores."""
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.xdist_group("browser"))
