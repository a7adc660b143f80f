"""The cyclic garbage collector and a long-lived process's heap.

A started server (its imports, app, services and dashboard) holds about 237,000 objects, and a
worker (numpy, scipy, numba and the compiled simulation) a similar number, which live as long
as the process. Each full collection scanned them all again while the process's loop waited:
64-340 ms apiece, measured in a serve process's start-up under load. :func:`freeze_heap`,
once the process is started, puts them in the collector's permanent generation
(``gc.freeze``), so a full collection scans only what came after (sessions, runs, frames). In
a worker forked from the warm forkserver it also keeps the collector from writing to the
pages it shares with its parent.
"""

from __future__ import annotations

import gc


def freeze_heap(collect: bool = True) -> int:
    """Freeze every object the process holds (after a collection, with ``collect``: the
    garbage among them would be kept for good); returns how many are frozen. A worker skips
    the collection, which took 214 ms of its start at 127,000 objects (under load): forked
    from the forkserver, it holds what that process built, and little garbage."""
    if collect:
        gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
