"""Running the command line as a user does: ``python -m auv_ppc ARGS`` in its own process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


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


def quick_report(command: str, duration: float, out: Path, data: Path) -> subprocess.CompletedProcess:
    """``auv-ppc COMMAND --quick`` (reproduce, robustness) with runs of ``duration`` s on a
    local pool of 2, its report into ``out`` and its study store in ``data``; it must succeed."""
    env = {k: v for k, v in os.environ.items() if k != "AUV_PPC_DASK_SCHEDULER"}
    args = [command, "--quick", "--duration", str(duration), "--out-dir", str(out)]
    proc = auv_ppc([*args, "--data-dir", str(data), "--workers", "2"], env, out)
    assert proc.returncode == 0, proc.stderr
    return proc
