"""``python -m auv_ppc.bench`` lists every bench of the package, one line each, and nothing
that is not one (a bench added or moved without its line fails here)."""

from __future__ import annotations

from pathlib import Path

from auv_ppc.bench import __main__ as index

BENCH_DIR = Path(index.__file__).parent
NOT_BENCHES = {"__init__", "__main__", "common"}


def test_every_bench_module_has_one_line_and_every_line_a_module():
    modules = {p.stem for p in BENCH_DIR.glob("*.py")} - NOT_BENCHES
    assert set(index.BENCHES) == modules
    lines = index.lines()
    assert len(lines) == len(modules)
    for name, line in zip(index.BENCHES, lines):
        assert line.startswith(f"python -m auv_ppc.bench.{name} ") and len(line) <= 100


def test_the_index_prints_its_lines_and_refuses_arguments(capsys):
    assert index.main([]) == 0
    assert capsys.readouterr().out.splitlines() == index.lines()
    assert index.main(["sim"]) == 2
