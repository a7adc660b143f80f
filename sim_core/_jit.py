"""One place that decides how the numerics are compiled.

``NUMBA_DISABLE_JIT=1`` turns every function below into plain Python (numba's own switch);
the benchmark uses that to time the same code interpreted.
"""

import numba

jit = numba.njit(cache=True, fastmath=False, error_model="numpy")
