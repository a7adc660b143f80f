"""Known vulnerabilities in the pinned versions of constraints.txt, from PyPI's advisories.

    python3 scripts/audit_pins.py [constraints.txt] [--strict]

PyPI publishes the advisories of the Python Packaging Advisory Database (the source pip-audit's
default service reads) in its JSON API: ``/pypi/NAME/VERSION/json`` for a given release, and
``/pypi/NAME/json`` for the latest one. This is that check without pip-audit's machinery, for
machines (such as this project's CI) whose access to PyPI serves only the project endpoint:
a pin is audited from the release endpoint where it answers, else from the project endpoint
when the pin is the latest release; a pin behind the latest one then cannot be audited, and is
listed as such. Exit 1 when a pin has a vulnerability not in ``IGNORED``, or when nothing could
be audited at all; with ``--strict`` also when any pin could not be audited. Standard library
only, so it runs before (or without) the project's venv.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

PYPI = os.environ.get("AUDIT_PYPI_URL", "https://pypi.org/pypi").rstrip("/")

#: advisories accepted for now, by id (PYSEC-, GHSA- or CVE-): each with why it does not
#: apply or cannot be fixed yet. Empty: no pin has a known vulnerability.
IGNORED: dict[str, str] = {}

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)")


@dataclass
class Audit:
    name: str
    version: str
    source: str = ""  # "release", "latest", or "" when it could not be audited
    latest: str = ""
    error: str = ""
    vulns: list[dict[str, object]] = field(default_factory=list)


def pins(path: Path) -> list[tuple[str, str]]:
    out = []
    for line in path.read_text().splitlines():
        m = PIN.match(line.strip())
        if m:
            out.append((m.group(1), m.group(2)))
    return out


def _get(url: str, timeout: float) -> dict[str, object] | None:
    """The JSON at ``url``; None for a 404."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            data = json.load(response)
    except urllib.error.HTTPError as exc:
        if exc.code == 404:
            return None
        raise
    if not isinstance(data, dict):
        raise ValueError(f"{url}: not a JSON object")
    return data


def ids(vuln: dict[str, object]) -> list[str]:
    aliases = vuln.get("aliases")
    return [str(vuln.get("id"))] + ([str(x) for x in aliases] if isinstance(aliases, list) else [])


def _live(vulns: object) -> list[dict[str, object]]:
    """The advisories not withdrawn, each once (PyPI may list one under its PYSEC and its
    GHSA id, each naming the other as an alias)."""
    out: list[dict[str, object]] = []
    seen: set[str] = set()
    for v in vulns if isinstance(vulns, list) else []:
        if isinstance(v, dict) and not v.get("withdrawn") and not seen.intersection(ids(v)):
            seen.update(ids(v))
            out.append(v)
    return out


def audit(name: str, version: str, timeout: float, base: str = PYPI) -> Audit:
    a = Audit(name, version)
    try:
        release = _get(f"{base}/{name}/{version}/json", timeout)
        if release is not None:
            a.source, a.vulns = "release", _live(release.get("vulnerabilities"))
            return a
        project = _get(f"{base}/{name}/json", timeout)
        if project is None:
            a.error = "not on PyPI"
            return a
        info = project.get("info")
        a.latest = str(info.get("version")) if isinstance(info, dict) else ""
        if a.latest == version:  # the project endpoint's advisories are the latest release's
            a.source, a.vulns = "latest", _live(project.get("vulnerabilities"))
    except (OSError, ValueError) as exc:
        a.error = str(exc)
    return a


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("constraints", nargs="?", default="constraints.txt", type=Path)
    ap.add_argument("--strict", action="store_true", help="fail when any pin cannot be audited")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per request (default: 30)")
    args = ap.parse_args(argv)

    wanted = pins(args.constraints)
    if not wanted:
        print(f"audit: no name==version pins in {args.constraints}", file=sys.stderr)
        return 1
    with ThreadPoolExecutor(8) as pool:
        results = list(pool.map(lambda p: audit(p[0], p[1], args.timeout), wanted))

    found = 0
    for a in results:
        for v in a.vulns:
            names = ids(v)
            fixed_in = v.get("fixed_in")
            fixed = ", ".join(str(x) for x in fixed_in) if isinstance(fixed_in, list) and fixed_in else "none"
            reason = next((IGNORED[i] for i in names if i in IGNORED), None)
            tag = f"ignored ({reason})" if reason else "VULNERABLE"
            print(f"{tag}: {a.name}=={a.version}: {' / '.join(names)}; fixed in: {fixed}")
            found += reason is None
    audited = [a for a in results if a.source]
    behind = [a for a in results if not a.source and not a.error]
    errors = [a for a in results if a.error]
    by_release = sum(a.source == "release" for a in audited)
    print(
        f"audit: {len(audited)} of {len(results)} pins audited ({by_release} from their release's "
        f"advisories, {len(audited) - by_release} as the latest release); "
        f"{found} with a known vulnerability not ignored"
    )
    if behind:
        print(
            "audit: not audited (behind the latest release, whose advisories are all this access "
            "to PyPI serves): " + ", ".join(f"{a.name}=={a.version} (latest {a.latest})" for a in behind)
        )
    for a in errors:
        print(f"audit: {a.name}=={a.version}: {a.error}", file=sys.stderr)
    if found or not audited or errors:
        return 1
    return 1 if args.strict and behind else 0


if __name__ == "__main__":
    sys.exit(main())
