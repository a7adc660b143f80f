"""Type aliases of the numerics (for annotations only; numba ignores them).

The compiled functions take flat float64 arrays (state, parameter vector, table, records),
int64 arrays (the integrator's counters, pivots) and float scalars; small vectors and
matrices travel as tuples (no heap allocation in the hot loop).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: a float64 array (state ``y``, parameter vector ``p``, table ``tab``, records, ...)
FloatArray = NDArray[np.float64]
#: an int64 array (the integrator's ``ist`` counters, LU pivots, row indices)
IntArray = NDArray[np.int64]
#: a 3-vector as a tuple, e.g. (x, y, psi) or (u, v, r)
Vec3 = tuple[float, float, float]
#: a 3x3 matrix as a tuple of rows
Mat3 = tuple[Vec3, Vec3, Vec3]
#: a 3-vector argument: a tuple inside the compiled loop, an array when called from Python
#: (numba compiles each kind once)
Vec3Like = Vec3 | FloatArray
