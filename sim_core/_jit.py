"""One place that decides how the numerics are compiled.

``NUMBA_DISABLE_JIT=1`` turns every function below into plain Python (numba's own switch);
the benchmark uses that to time the same code interpreted.
"""

import numba

jit = numba.njit(cache=True, fastmath=False, error_model="numpy")

#: For functions that take another compiled function as an argument (the integrators):
#: numba keys their on-disk cache on that argument's identity, new in every process, so
#: caching them would only grow the cache (numba issue #6251) until saving fails.
jit_uncached = numba.njit(cache=False, fastmath=False, error_model="numpy")
