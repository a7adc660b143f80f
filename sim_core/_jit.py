"""One place that decides how the numerics are compiled.

Every compiled function is cached on disk (numba's ``cache=True``), so a second process
loads machine code instead of compiling. The cache lives in :func:`cache_dir`:
``$NUMBA_CACHE_DIR/sim_core-<digest>``, by default under ``$XDG_CACHE_HOME`` (or
``~/.cache``) ``/auv-ppc/numba``. The digest is a hash of every source file of sim_core:
numba checks only the timestamp of a function's own file, so a cached integrator would
otherwise keep the old closed loop after an edit to, say, ppc.py. A new digest starts an
empty directory and removes the other ``sim_core-*`` directories beside it, so the cache
does not pile up. The cache is safe to delete at any time: the next process compiles again
(about half a minute on this project's 2-core machine).

The integrators call the models by code (:mod:`sim_core.models`) rather than receiving model
functions as arguments: a function taking another compiled function as an argument is keyed
on that argument's identity, new in every process, so caching it added an entry per process
until saving failed (numba issue #6251).

``NUMBA_DISABLE_JIT=1`` turns every function below into plain Python (numba's own switch);
the benchmark uses that to time the same code interpreted.

Typing: numba ships no type information, so ``numba.njit`` is untyped. :func:`jit` gives
the decorator a signature that keeps the decorated function's own (a compiled dispatcher is
called like the Python function it compiles). Numba compiles from the Python source and
ignores annotations; the kernels' modules use ``from __future__ import annotations``, so
annotations stay strings and never reach numba.
"""

from __future__ import annotations

import os
import shutil
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import ParamSpec, TypeVar, cast

import numba

from sim_core.cache import code_digest

_P = ParamSpec("_P")
_R = TypeVar("_R")


#: the cache directory's key (public as :func:`sim_core.cache.code_digest`); looked up here
#: by this name when the directory is chosen, so a test may stand another digest in for it
_sources_digest = code_digest


def cache_dir() -> Path:
    """Where the compiled functions of this version of sim_core are cached (see above)."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(xdg, "auv-ppc", "numba")
    return Path(base) / f"sim_core-{_sources_digest()}"


STALE_AFTER_S = 86_400.0  # another version's directory untouched this long is removed


def _use_cache_dir() -> None:
    here = cache_dir()
    if not here.exists():
        # another version's directories would never load again; those used within the last
        # day are kept, as a process of that version may still be running
        for old in here.parent.glob("sim_core-*"):
            if time.time() - old.stat().st_mtime > STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
        here.mkdir(parents=True, exist_ok=True)
    # numba reads this when each function below is decorated, i.e. at import
    numba.config.CACHE_DIR = str(here)  # type: ignore[attr-defined]  # set by numba at import


_use_cache_dir()
_njit_cached = numba.njit(cache=True, fastmath=False, error_model="numpy")


def jit(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Compile ``fn`` (cached on disk); typed as ``fn`` itself."""
    return cast("Callable[_P, _R]", _njit_cached(fn))


def interpreted(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """``fn`` as plain Python, down to every compiled function it calls: nothing compiles.

    For a few evaluations where compiling (or loading the cache) would cost more than
    interpreting, such as checking a Scenario's initial state when it is validated. The clone
    runs the same source as the compiled function, so it computes the same formulas; only
    the last bits of libm calls may differ from numba's. Plain Python raises
    ZeroDivisionError where the compiled code (``error_model="numpy"``) gives inf.
    """
    return cast("Callable[_P, _R]", _plain(fn, {}))


def _plain(obj: object, memo: dict[int, object]) -> object:
    """A compiled function or a sim_core module, with its compiled callees made plain."""
    if id(obj) in memo:
        return memo[id(obj)]
    if isinstance(obj, types.ModuleType):
        proxy = types.SimpleNamespace()
        memo[id(obj)] = proxy
        for name, value in vars(obj).items():
            setattr(proxy, name, _plain(value, memo) if _is_ours(value) else value)
        return proxy
    py = getattr(obj, "py_func", None)
    if not isinstance(obj, numba.core.registry.CPUDispatcher) or py is None:
        return obj
    names: dict[str, object] = dict(py.__globals__)
    clone = types.FunctionType(py.__code__, names, py.__name__, py.__defaults__, py.__closure__)
    memo[id(obj)] = clone
    for name, value in py.__globals__.items():
        if _is_ours(value):
            names[name] = _plain(value, memo)
    return clone


def _is_ours(value: object) -> bool:
    """A compiled function, or a module of this package (whose compiled functions a
    function reaches as ``module.name``)."""
    if isinstance(value, types.ModuleType):
        return value.__name__.startswith(__package__ + ".")
    return isinstance(value, numba.core.registry.CPUDispatcher)
