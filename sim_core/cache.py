"""The compile cache's key, public: :func:`code_digest`.

The compiled functions are cached on disk in a directory named after a digest of every
source file of sim_core (:mod:`sim_core._jit` explains why). The same digest says which
version of the simulation computed a result: a study stores it beside its samples, and a
Dask engine refuses workers whose digest differs from its own. This module is the one place
that computes it; it imports nothing that compiles.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["code_digest"]


def code_digest() -> str:
    """16 hex digits of the SHA-256 of sim_core's sources (each ``*.py`` file of the
    package, by name and content, in name order): equal digests, the same simulation."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]
