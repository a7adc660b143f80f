"""The recorded series as CSV (the CLI's columns and header) or columnar JSON, streamed.

Stored values are float32 (t is exact), so they are written with 7 significant digits; t
with 10, as the CLI does.

Both formats are produced from storage a range of rows at a time (each range read and
formatted in a thread, off the event loop), so an export holds one range, never the whole
run: its memory does not grow with the run. A row's text does not depend on the range it
came in, so the bytes are the same whatever the range size. CSV goes row range by row
range; columnar JSON goes column by column, each column by ranges (storage hands over just
that column of each stored chunk).
"""

from __future__ import annotations

import asyncio
import io
import json
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import numpy as np

from sim_core.simulate import COLUMNS

_FMT = ["%.10g"] + ["%.7g"] * (len(COLUMNS) - 1)

#: rows [start, stop) as (stop - start, len(COLUMNS)) float64
RowReader = Callable[[int, int], np.ndarray]
#: rows [start, stop) of column j of COLUMNS as float64
ColumnReader = Callable[[int, int, int], np.ndarray]


@dataclass(eq=False)
class Export:
    """One export being streamed: its pieces, and the slot it holds until :meth:`close`."""

    pieces: AsyncIterator[bytes]
    release: Callable[[], None] = field(repr=False)
    media_type: str
    filename: str

    def __aiter__(self) -> AsyncIterator[bytes]:
        return self.pieces

    async def close(self) -> None:
        """Stop reading and give the slot back (safe to call twice)."""
        try:
            aclose = getattr(self.pieces, "aclose", None)
            if aclose is not None:
                await aclose()
        finally:
            self.release()

    async def __aenter__(self) -> Export:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


def csv_header() -> bytes:
    return (",".join(COLUMNS) + "\n").encode()


def csv_block(rows: np.ndarray) -> bytes:
    """Rows as CSV lines (no header), ASCII (into bytes: a text buffer would take 4 bytes a
    character)."""
    buf = io.BytesIO()
    np.savetxt(buf, rows, delimiter=",", fmt=_FMT)
    return buf.getvalue()


def json_values(col: np.ndarray, fmt: str) -> str:
    """Values as a JSON array's items, comma-separated, without brackets (null for NaN/inf)."""
    if len(col) == 0:
        return ""
    text = ((fmt + ",") * len(col))[:-1] % tuple(col.tolist())
    if not np.isfinite(col).all():  # JSON has no NaN: null
        parts = text.split(",")
        text = ",".join("null" if p in ("nan", "-nan", "inf", "-inf") else p for p in parts)
    return text


async def csv_stream(
    read: RowReader, n_rows: int, chunk_rows: int, meta: list[str] | tuple[()] = ()
) -> AsyncIterator[bytes]:
    """The CSV of rows [0, n_rows), ``chunk_rows`` rows at a time, after the commented
    ``meta`` lines (``sim_core.presets.csv_metadata``: read it with ``comments="#"``)."""

    def piece(a: int, b: int) -> bytes:
        return csv_block(read(a, b))

    if meta:
        yield ("\n".join(meta) + "\n").encode()
    yield csv_header()
    for a in range(0, n_rows, chunk_rows):
        yield await asyncio.to_thread(piece, a, min(n_rows, a + chunk_rows))


async def json_stream(
    run_id: str, record_rate: float, read: ColumnReader, n_rows: int, chunk_rows: int
) -> AsyncIterator[bytes]:
    """``{"run_id", "columns", "rows", "record_rate", "data": {column: [...]}}``, one column
    at a time, ``chunk_rows`` values of it at a time."""

    def piece(j: int, a: int, b: int) -> bytes:
        return (("" if a == 0 else ",") + json_values(read(j, a, b), _FMT[j])).encode()

    head = {"run_id": run_id, "columns": list(COLUMNS), "rows": int(n_rows), "record_rate": record_rate}
    yield (json.dumps(head)[:-1] + ', "data": {').encode()
    for j, name in enumerate(COLUMNS):
        yield (("" if j == 0 else ", ") + f'"{name}": [').encode()
        for a in range(0, n_rows, chunk_rows):
            yield await asyncio.to_thread(piece, j, a, min(n_rows, a + chunk_rows))
        yield b"]"
    yield b"}}"
