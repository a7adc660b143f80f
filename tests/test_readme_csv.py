"""The README's snippet for reading a run's CSV runs as written, on a real file.

The snippet reads ``run.csv`` in the working directory, so the test writes one there (a short
modified run, so that the file has ``# changed:`` lines as well as the scenario and law), runs
the README's block in that directory and checks what it read against the recorded rows.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

import numpy as np
import pytest

from sim_core.presets import load_preset, with_overrides
from sim_core.simulate import COLUMNS, simulate

README = Path(__file__).resolve().parents[1] / "README.md"


def csv_snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    found = [b for b in blocks if 'read_csv("run.csv"' in b]
    assert len(found) == 1, "the README has one CSV-reading snippet"
    return found[0]


def test_the_readmes_csv_snippet_reads_a_run_file_as_written(tmp_path):
    sc = with_overrides(load_preset("demo-sinusoid"), {"duration": 2.0, "controller.gains.K2": 70.0})
    res = simulate(sc)
    path = tmp_path / "run.csv"
    res.to_csv(path, sc)
    meta = [line for line in path.read_text().splitlines() if line.startswith("#")]
    assert any(line.startswith("# changed: K2") for line in meta)  # the lines a reader must skip
    here, out, env = Path.cwd(), io.StringIO(), {}
    os.chdir(tmp_path)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(csv_snippet(), "README.md", "exec"), env)
    finally:
        os.chdir(here)
    # every column, every row, by name: the file holds %.10g of each value
    assert list(env["df"].columns) == list(COLUMNS) and len(env["df"]) == len(res.data["t"])
    for c in COLUMNS:
        np.testing.assert_allclose(env["df"][c].to_numpy(), res.data[c], rtol=1e-9, atol=1e-300)
        np.testing.assert_allclose(env["table"][c], res.data[c], rtol=1e-9, atol=1e-300)
    assert len(env["rows"]) == len(res.data["t"]) and float(env["rows"][-1]["e_y"]) == pytest.approx(
        res.data["e_y"][-1], rel=1e-9
    )
    assert out.getvalue().split()[-1] == "0"  # the first row's t, as the text reads it
