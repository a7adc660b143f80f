"""Files of a data directory, private to the user who runs the tools.

A data directory holds every run's and study's results, and the hashes of the tokens that
control them: other local users have no business reading them. A new data directory is made
0700 (an existing one keeps its mode; the log names it, at info, if others may read it), and each
database 0600 before SQLite opens it. SQLite creates a database's ``-wal`` and ``-shm`` files
with the database's own mode, so they follow. Used by the study store here and by the run
service's storage above (``server.storage``, ``server.studies``).
"""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path

log = logging.getLogger("auv_ppc.files")

DIR_MODE = 0o700
FILE_MODE = 0o600


def private_dir(path: Path) -> None:
    """Create ``path`` (and missing parents) as 0700. An existing directory keeps its mode
    (it may be one the person chose to share, or their home): if others may read it, the
    log says so once, at info (a start's first lines are kept for what is wrong)."""
    if not path.exists():
        path.mkdir(mode=DIR_MODE, parents=True, exist_ok=True)
        os.chmod(path, DIR_MODE)  # whatever the umask
        return
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077 and path not in _warned:
        _warned.add(path)
        log.info(
            "%s is mode %o: other local users may read the runs and studies in it (chmod 700 %s)",
            path,
            mode,
            path,
        )


_warned: set[Path] = set()


def private_database(path: Path) -> None:
    """Make the directory of database ``path`` private, create the file 0600 if missing,
    and narrow an existing one (and its -wal and -shm files) to 0600."""
    private_dir(path.parent)
    fd = os.open(path, os.O_RDONLY | os.O_CREAT, FILE_MODE)
    os.close(fd)
    for p in (path, Path(f"{path}-wal"), Path(f"{path}-shm")):
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        if st.st_uid == os.getuid() and stat.S_IMODE(st.st_mode) != FILE_MODE:
            os.chmod(p, FILE_MODE)
