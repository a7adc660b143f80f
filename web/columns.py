"""The columns of the rows a run streams (``COL``: index by name; ``sim_core.simulate.COLUMNS``)."""

from __future__ import annotations

from sim_core.simulate import COLUMNS

#: column index by name (the rows streamed by the run service have these columns)
COL = {name: i for i, name in enumerate(COLUMNS)}
