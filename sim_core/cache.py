"""The compile cache's key, public: :func:`code_digest`.

The compiled functions are cached on disk in a directory named after a digest of every
source file of sim_core (:mod:`sim_core._jit` explains why). The same digest says which
version of the simulation computed a result: a study stores it beside its samples, and a
Dask engine refuses workers whose digest differs from its own. This module is the one place
that computes it; it imports nothing that compiles.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["code_digest"]


def code_digest() -> str:
    """16 hex digits of the SHA-256 of sim_core's sources (each ``*.py`` file of the
    package, by name and content, in name order): equal digests, the same simulation.

    The digest is kept while no source file's size or modification time changes: a study's
    id and every study request ask for it, and reading and hashing the sources each time
    took 1.4 ms of the server's event loop."""
    global _kept
    here = Path(__file__).parent
    stats = ((e.name, e.stat()) for e in os.scandir(here) if e.name.endswith(".py"))
    stamp = tuple(sorted((name, st.st_mtime_ns, st.st_size) for name, st in stats))
    if _kept is not None and _kept[0] == stamp:
        return _kept[1]
    h = hashlib.sha256()
    for name, _, _ in stamp:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    digest = h.hexdigest()[:16]
    _kept = (stamp, digest)
    return digest


#: the last digest, and the names, times and sizes of the sources it was computed from
_kept: tuple[tuple[tuple[str, int, int], ...], str] | None = None
