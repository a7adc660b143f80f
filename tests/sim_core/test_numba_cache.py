"""The on-disk numba cache (sim_core/_jit.py): everything is cached, and it must not grow.

The integrators once took the model function as an argument; numba keys such a function's
cache on the argument's identity, which is new in every process, so a cached integrator added
an entry per process until saving failed (numba issue #6251). They now call the models by
code (sim_core.models): the integrators are cached too, and a second process must load them,
writing nothing. Each test uses its own cache directory.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

RUN = "from sim_core import Scenario, simulate; r = simulate(Scenario(duration=0.01)); print(r.status)"


@pytest.mark.slow
def test_cache_does_not_grow_across_processes(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    sizes = []
    for _ in range(3):
        proc = subprocess.run(
            [sys.executable, "-c", RUN], capture_output=True, text=True, env=env, timeout=300
        )
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == "finished"
        sizes.append(sorted(p.name for p in tmp_path.rglob("*.nbc")))
    # the model functions and the integrators are cached (the first process wrote them) ...
    assert any("closed_loop" in name for name in sizes[0]), sizes[0]
    assert any("integrators.advance" in name for name in sizes[0]), sizes[0]
    # ... and later processes load them and add nothing
    assert sizes[1] == sizes[0] and sizes[2] == sizes[0]


def test_cache_directory_is_keyed_on_the_sources(tmp_path, monkeypatch):
    """An edit to any sim_core source gives another directory (numba itself checks only the
    timestamp of a function's own file), and only the current one is kept."""
    from sim_core import _jit

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    here = _jit.cache_dir()
    assert here.parent == tmp_path and here.name.startswith("sim_core-")
    monkeypatch.setattr(_jit, "_sources_digest", lambda: "0" * 16)
    assert _jit.cache_dir() != here
    stale, recent = tmp_path / "sim_core-stale", tmp_path / "sim_core-recent"
    stale.mkdir()
    recent.mkdir()
    old = time.time() - _jit.STALE_AFTER_S - 60.0
    os.utime(stale, (old, old))
    monkeypatch.setattr(_jit.numba.config, "CACHE_DIR", _jit.numba.config.CACHE_DIR)  # restored after
    _jit._use_cache_dir()
    # another version's directory is removed once unused for a day; one in use is kept
    assert not stale.exists() and recent.is_dir() and _jit.cache_dir().is_dir()


def test_the_code_digest_is_of_the_sources_and_follows_an_edit(tmp_path, monkeypatch):
    """code_digest keeps its value while no source changes (the server asks it on every
    study request); an edited source, even of the same size, gives the new digest at once."""
    import hashlib
    import os

    from sim_core import cache

    def direct() -> str:
        h = hashlib.sha256()
        for p in sorted(tmp_path.glob("*.py")):
            h.update(p.name.encode())
            h.update(p.read_bytes())
        return h.hexdigest()[:16]

    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not a source\n")
    monkeypatch.setattr(cache, "__file__", str(tmp_path / "cache.py"))
    monkeypatch.setattr(cache, "_kept", None)
    first = cache.code_digest()
    assert first == direct() and cache.code_digest() == first
    b = tmp_path / "b.py"
    b.write_text("y = 3\n")  # same size; the time is set apart in case the clock is coarse
    st = b.stat()
    os.utime(b, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert cache.code_digest() == direct() != first
    (tmp_path / "c.py").write_text("")
    assert cache.code_digest() == direct()
