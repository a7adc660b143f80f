"""Running the command line as a user does: ``python -m auv_ppc ARGS`` in its own process."""

from __future__ import annotations

import subprocess
import sys


def auv_ppc(args, env, cwd, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m auv_ppc *args`` with ``env`` in ``cwd``; its output captured as text."""
    return subprocess.run(
        [sys.executable, "-m", "auv_ppc", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )
