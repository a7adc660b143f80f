"""The users file (``--users FILE``, ``AUV_PPC_USERS_FILE``): each person their own token.

One user a line, ``NAME SHA256``: a name and the SHA-256 (hex) of that user's token, never
the token itself. ``auv-ppc user add NAME`` makes a new random token (32 bytes,
:func:`server.tokens.new_token`), prints it once and appends its hash; lines starting with
``#`` and blank lines are skipped. The file is written 0600 (atomically: a new file
replaces the old one).

A user's token lets its holder in as the server token does (:class:`server.security.Guard`),
and names them: their quotas are their own (:func:`server.quotas.client_key` is
``user:NAME``), they control the runs and studies they started with their token alone, and
the dashboard shows their name. The admin token stays the one that controls everything. The
server reads the file when it starts: a user added later is known after a restart.
"""

from __future__ import annotations

import hmac
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from server.tokens import new_token, token_hash

#: a user's name: what the page shows and the quota key carries
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}")
_HASH_PATTERN = re.compile(r"[0-9a-f]{64}")
HEADER = "# auv-ppc users: NAME SHA256-of-their-token, one a line (auv-ppc user add NAME)\n"


class UsersFileError(ValueError):
    """The users file cannot be read as one, or a user cannot be added (the message says
    which line or name)."""


def check_name(name: str) -> str:
    """``name`` if it is a valid user name, else UsersFileError naming the rule."""
    if not NAME_PATTERN.fullmatch(name):
        raise UsersFileError(
            f"user name {name[:80]!r}: 1 to 64 characters, letters, digits and _ . @ -, "
            "starting with a letter or digit"
        )
    return name


@dataclass(frozen=True)
class Users:
    """Who holds which token: token hash -> name (empty without a users file)."""

    by_hash: dict[str, str] = field(default_factory=dict)

    def who(self, token: str | None) -> str | None:
        """The name of the user whose token this is, None if it is no user's."""
        if token is None or not self.by_hash:
            return None
        digest = token_hash(token)
        # the hashes are compared in constant time, each (a dict lookup would be too:
        # a 256-bit token's hash says nothing of it, but this costs nothing at these sizes)
        found = None
        for stored, name in self.by_hash.items():
            if hmac.compare_digest(stored, digest):
                found = name
        return found

    @property
    def names(self) -> list[str]:
        return sorted(self.by_hash.values())


def _lines(path: Path) -> list[tuple[int, str, str]]:
    """The (line number, name, hash) of each user of the file; UsersFileError naming a bad line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsersFileError(f"users file {path}: no such file (auv-ppc user add NAME makes it)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsersFileError(f"users file {path}: cannot read it: {exc}") from None
    found: list[tuple[int, str, str]] = []
    names: set[str] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2 or not NAME_PATTERN.fullmatch(parts[0]) or not _HASH_PATTERN.fullmatch(parts[1]):
            raise UsersFileError(
                f"users file {path}, line {number}: expected NAME and the 64 hex digits of a "
                "SHA-256, separated by a space"
            )
        if parts[0] in names:
            raise UsersFileError(f"users file {path}, line {number}: user {parts[0]!r} is named twice")
        names.add(parts[0])
        found.append((number, parts[0], parts[1]))
    return found


def read_users(path: Path | None) -> Users:
    """The users of ``path`` (none without one); UsersFileError if it cannot be read."""
    if path is None:
        return Users()
    return Users({digest: name for _, name, digest in _lines(Path(path))})


def add_user(path: Path, name: str) -> str:
    """Add ``name`` with a new token to the users file (made if need be, 0600); returns the
    token, which is stored nowhere. UsersFileError if the name is taken or invalid."""
    check_name(name)
    path = Path(path)
    existing = _lines(path) if path.exists() else []
    if any(n == name for _, n, _ in existing):
        raise UsersFileError(
            f"users file {path}: user {name!r} exists already (remove its line to give them a new token)"
        )
    token = new_token()
    body = HEADER + "".join(f"{n} {d}\n" for _, n, d in existing) + f"{name} {token_hash(token)}\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".users-", dir=path.parent)  # mkstemp: mode 0600
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(body)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return token
