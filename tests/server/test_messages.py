"""The service-worker messages survive the pipe (multiprocessing pickles them) intact."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np

from server import messages as M
from sim_core.outcome import EndCause

ROWS = np.arange(12.0).reshape(3, 4)

EXAMPLES = [
    M.StartRun("r1", '{"duration": 2}', "max", 30.0, False),
    M.ControlRun("r1", 7, "set_gains", {"K2": [1.0, 2.0]}),
    M.StopRun("r1", "shutdown"),
    M.Exit(),
    M.Ready(1234, 1.5, inherited=True),
    M.Frames("r1", 1.7e9, 0.5, ROWS),
    M.Chunk("r1", 100, ROWS.astype(np.float32), 1.0),
    M.Applied("r1", 7, {"t": 0.5, "type": "pause"}),
    M.Rejected("r1", 8, ["K2: must be greater than 0 (got -1)"]),
    M.Ended("r1", "diverged", EndCause.SWAY_MISMATCH, "a sentence", 24.259, {"iae_norm": None}, {}),
    M.Load(12.5, {"r1": 0.0014}),
]


def test_every_message_round_trips_through_pickle_field_by_field():
    kinds = {type(m) for m in EXAMPLES}
    # every message the module defines is exercised here
    assert kinds == set(M.ToWorker.__args__) | set(M.FromWorker.__args__)
    for msg in EXAMPLES:
        back = pickle.loads(pickle.dumps(msg))
        assert type(back) is type(msg)
        for f in dataclasses.fields(msg):
            a, b = getattr(msg, f.name), getattr(back, f.name)
            if isinstance(a, np.ndarray):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            else:
                assert a == b and type(a) is type(b)


def test_messages_are_immutable():
    msg = M.StopRun("r1", "cancel")
    try:
        msg.why = "shutdown"  # type: ignore[misc]
    except dataclasses.FrozenInstanceError:
        return
    raise AssertionError("a message could be changed after it was made")
