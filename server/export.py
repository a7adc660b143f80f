"""The recorded series as CSV (the CLI's columns and header) or columnar JSON, streamed.

Stored values are float32 (t is exact), so they are written with 7 significant digits; t
with 10, as the CLI does.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import numpy as np

from sim_core.simulate import COLUMNS

_ROWS_PER_PIECE = 5000
_FMT = ["%.10g"] + ["%.7g"] * (len(COLUMNS) - 1)


def csv_pieces(rows: np.ndarray) -> Iterator[str]:
    yield ",".join(COLUMNS) + "\n"
    for i in range(0, len(rows), _ROWS_PER_PIECE):
        buf = io.StringIO()
        np.savetxt(buf, rows[i : i + _ROWS_PER_PIECE], delimiter=",", fmt=_FMT)
        yield buf.getvalue()


def _json_array(col: np.ndarray, fmt: str) -> str:
    if len(col) == 0:
        return "[]"
    text = ((fmt + ",") * len(col))[:-1] % tuple(col.tolist())
    if not np.isfinite(col).all():  # JSON has no NaN: null
        parts = text.split(",")
        text = ",".join("null" if p in ("nan", "-nan", "inf", "-inf") else p for p in parts)
    return "[" + text + "]"


def json_pieces(run_id: str, record_rate: float, rows: np.ndarray) -> Iterator[str]:
    head = {"run_id": run_id, "columns": list(COLUMNS), "rows": int(len(rows)), "record_rate": record_rate}
    yield json.dumps(head)[:-1] + ', "data": {'
    for j, name in enumerate(COLUMNS):
        sep = "" if j == 0 else ", "
        yield f'{sep}"{name}": ' + _json_array(rows[:, j], _FMT[j])
    yield "}}"
