"""One place that decides how the numerics are compiled.

``NUMBA_DISABLE_JIT=1`` turns every function below into plain Python (numba's own switch);
the benchmark uses that to time the same code interpreted.

Typing: numba ships no type information, so ``numba.njit`` is untyped. :func:`jit` and
:func:`jit_uncached` give the decorator a signature that keeps the decorated function's own
(a compiled dispatcher is called like the Python function it compiles). Numba compiles from
the Python source and ignores annotations; the kernels' modules use
``from __future__ import annotations``, so annotations stay strings and never reach numba.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ParamSpec, TypeVar, cast

import numba

_P = ParamSpec("_P")
_R = TypeVar("_R")

_njit_cached = numba.njit(cache=True, fastmath=False, error_model="numpy")
#: For functions that take another compiled function as an argument (the integrators):
#: numba keys their on-disk cache on that argument's identity, new in every process, so
#: caching them would only grow the cache (numba issue #6251) until saving fails.
_njit_uncached = numba.njit(cache=False, fastmath=False, error_model="numpy")


def jit(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Compile ``fn`` (cached on disk); typed as ``fn`` itself."""
    return cast("Callable[_P, _R]", _njit_cached(fn))


def jit_uncached(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Compile ``fn`` without the on-disk cache (see above); typed as ``fn`` itself."""
    return cast("Callable[_P, _R]", _njit_uncached(fn))
