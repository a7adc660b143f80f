"""Imported once, by the forkserver process that forks the workers (see :mod:`server.pool`).

Importing it loads the compiled simulation (numba's on-disk cache, or a compile when there
is none), so every worker forked afterwards starts with it in memory and is ready in
milliseconds, not the ~2 s a fresh interpreter needs to import numpy, scipy and numba and
load the cache. A failure here is not reported: each worker still runs its own warm-up
(:func:`server.worker.main`), which then fails visibly, in that worker, with its exit code.
"""

from __future__ import annotations

import gc

from server import worker

try:
    worker.warm_up()
except Exception:  # noqa: BLE001 - the worker repeats the warm-up and reports the error
    pass

# what was loaded stays out of the collector's reach, so a forked worker's collections do not
# touch (and copy) the pages it shares with this process
gc.freeze()
