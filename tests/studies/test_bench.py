"""The studies bench (auv_ppc/bench/studies.py) runs end to end and prints every figure it promises; it
asserts nothing about speed (the machine is shared), only that the figures are there and
make sense."""

from __future__ import annotations

import re

import pytest

from auv_ppc.bench import studies as bench
from studies.spec import Study

pytestmark = pytest.mark.timeout(180)


def test_the_bench_prints_bare_engine_and_load_figures(capsys):
    assert bench.main(["--samples", "12", "--duration", "2", "--bare", "2", "--no-dask"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].startswith("before: load average ")
    assert "12 samples of 2 s" in lines[1]
    bare = re.search(r"bare in process \(mean of 2\): ([\d.]+) ms CPU a sample, ([\d.]+) ms wall", out)
    assert bare and float(bare[1]) > 0 and float(bare[2]) > 0
    local = re.search(
        r"local engine, \d+ workers .*: ([\d.]+) s wall, .* (\d+) of 12 held; overhead a sample "
        r"([-+][\d.]+) ms wall .*, ([-+][\d.]+) ms CPU \(([\d.e+-]+) s CPU .*RSS (\d+) MiB at 1 samples, "
        r"(\d+) MiB at 12; after it load average",
        out,
    )
    assert local, out
    assert float(local[1]) > 0 and float(local[5]) > 0  # the workers' CPU was counted
    assert int(local[6]) > 0 and int(local[7]) > 0
    assert "dask" not in out  # --no-dask
    assert lines[-1].startswith("this process at the end: RSS") and "after: load average" in lines[-1]


def test_the_bench_study_draws_the_five_axes_from_its_seed():
    a, b = bench.spec(20, 5.0), bench.spec(20, 5.0)
    assert isinstance(a, Study) and a.n_samples == 20
    assert a.base_scenario().duration == 5.0
    assert [a.values(k) for k in range(20)] == [b.values(k) for k in range(20)]
    assert len(a.values(0)) == 5
