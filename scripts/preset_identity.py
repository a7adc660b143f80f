"""Every preset run on two versions of the code, and their outputs compared byte for byte.

For each preset that ``auv-ppc presets`` lists (or those named with ``--presets``), each
version runs ``auv-ppc run --preset NAME --out NAME.csv --no-progress`` in a process of its
own, its sources first on ``PYTHONPATH`` and with a numba cache directory of its own (two
trees of the same file names would otherwise overwrite each other's cache entries, as numba
keys them on the file name and checks the timestamp). Kept per preset and version, in
``WORK/old`` and ``WORK/new``: ``NAME.csv`` (the series, as ``auv-ppc run`` writes it) and
``NAME.json`` (its stdout, the status, end cause, metrics and solver counters, without the
wall time). Then every file of ``old`` is compared with its namesake in ``new`` byte for
byte, and the verdict printed: each file ``identical`` or ``DIFFERS`` (with the first
differing line), and the count of each. The exit code is 0 when every file is identical.

A version is a directory holding the repository (a checkout or a worktree) or a git
revision, checked out for the run into a temporary worktree (``git worktree add --detach``)
that is removed at the end. Runs already written are kept (``--rerun`` runs them again), so
an interrupted comparison can be resumed, and one version can be run ahead of the other:

    python scripts/preset_identity.py --old 0bbde7b --new . --work /tmp/ident   # both, then diff
    python scripts/preset_identity.py --old 0bbde7b --work /tmp/ident --only old  # one side
    python scripts/preset_identity.py --work /tmp/ident --only diff               # compare only

The paper presets run 500 s each (about two minutes on a 2-core machine): run it under
``nice``. The CSV holds ``%.10g``; the bit-level check of the integrators is
tests/sim_core/test_integrator_pins.py, this is the products' whole-run check.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIDES = ("old", "new")


def preset_names(tree: Path) -> list[str]:
    """The names `auv-ppc presets` lists, as ``tree``'s code lists them."""
    out = subprocess.run(
        [sys.executable, "-m", "auv_ppc", "presets"],
        env=version_env(tree, None),
        cwd=tree,
        capture_output=True,
        text=True,
        check=True,
    )
    return [line.split()[0] for line in out.stdout.splitlines() if line.strip()]


def version_env(tree: Path, cache: Path | None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    env.pop("NUMBA_DISABLE_JIT", None)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    return env


@contextlib.contextmanager
def checked_out(version: str) -> Iterator[Path]:
    """``version`` as a directory: itself if it is one, else a temporary worktree of it."""
    if Path(version).is_dir():
        yield Path(version).resolve()
        return
    tmp = Path(tempfile.mkdtemp(prefix="preset-identity-"))
    tree = tmp / "tree"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), version], check=True)
    try:
        yield tree
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False)
        tmp.rmdir()


def run_side(tree: Path, out: Path, names: list[str] | None, rerun: bool) -> None:
    """Write ``out/NAME.csv`` and ``out/NAME.json`` for each preset, with ``tree``'s code."""
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "numba-cache"
    for name in names or preset_names(tree):
        csv, js = out / f"{name}.csv", out / f"{name}.json"
        if csv.exists() and js.exists() and not rerun:
            print(f"  {out.name}/{name}: kept from an earlier run", flush=True)
            continue
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "auv_ppc", "run", "--preset", name, "--out", str(csv), "--no-progress"]
        proc = subprocess.run(cmd, env=version_env(tree, cache), cwd=tree, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} in {tree} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
        report = json.loads(proc.stdout)
        report["stats"].pop("wall_s", None)  # the one figure that is not the code's
        js.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        print(
            f"  {out.name}/{name}: {report['status']} at t = {report['t_end']:g} s, "
            f"{report['stats']['steps']:,} steps, {time.perf_counter() - t0:.0f} s wall",
            flush=True,
        )


def first_difference(a: bytes, b: bytes) -> str:
    """Where two files first differ: the line number and both lines."""
    la, lb = a.splitlines(), b.splitlines()
    for i, (x, y) in enumerate(zip(la, lb)):
        if x != y:
            return f"line {i + 1}: {x[:120]!r} against {y[:120]!r}"
    return f"one ends first: {len(la)} lines against {len(lb)}"


def compare(work: Path) -> int:
    """Print the verdict of each file of ``work/old`` against ``work/new``; 0 if all identical."""
    old, new = work / "old", work / "new"
    names = sorted({p.name for d in (old, new) for p in d.glob("*") if p.suffix in (".csv", ".json")})
    counts = {"identical": 0, "DIFFERS": 0, "missing": 0}
    for name in names:
        a, b = old / name, new / name
        if not (a.exists() and b.exists()):
            verdict, detail = "missing", f"only in {'old' if a.exists() else 'new'}"
        else:
            ba, bb = a.read_bytes(), b.read_bytes()
            verdict = "identical" if ba == bb else "DIFFERS"
            detail = f"{len(ba):,} bytes" if ba == bb else first_difference(ba, bb)
        counts[verdict] += 1
        print(f"  {name:<32} {verdict:<9} {detail}")
    print("  " + ", ".join(f"{v} {k}" for k, v in counts.items()) + f" of {len(names)} files")
    return 0 if names and counts["identical"] == len(names) else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default="main", help="the reference version: a directory or a git revision")
    ap.add_argument("--new", default=str(REPO), help="the version checked: a directory or a git revision")
    ap.add_argument("--work", required=True, type=Path, help="where the outputs are written and kept")
    ap.add_argument("--presets", nargs="*", help="these presets only (default: every one listed)")
    ap.add_argument("--only", choices=("old", "new", "diff"), help="run one side, or only compare")
    ap.add_argument("--rerun", action="store_true", help="run presets already written again")
    args = ap.parse_args(argv)
    for side in SIDES:
        if args.only in (None, side):
            with checked_out(getattr(args, side)) as tree:
                print(f"{side}: {tree}", flush=True)
                run_side(tree, args.work / side, args.presets, args.rerun)
    if args.only in (None, "diff"):
        print("old against new, byte for byte:")
        return compare(args.work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
