"""The websocket wire format of ``/ws/runs/{id}``, version 1 (README "Run service").

Every message is one JSON text object with the envelope ``type``, ``run_id``, ``seq`` (a
counter per connection, from 0). Server to client:

``hello``   protocol, scenario, columns, status, speed, frame_rate, events so far
``frames``  a batch of rows, columnar: ``data`` maps each column to a list; ``rows``,
            ``history`` (true while the backlog of a late join is sent), ``conflated`` (rows
            left out before this batch because the client fell behind), ``produced`` (unix
            time the worker released the batch), ``t_sim`` (simulated time reached)
``event``   a control applied at a step boundary: ``event`` = {t, type, ...}
``status``  a status change; ``final`` true on the last message (then the socket closes)
``ack``     the reply to a client message that carried an ``id``
``error``   a refused client message (``code``, ``message``, ``errors``); the socket stays open

Client to server: ``set_gains`` {gains: {...}}, ``pause``, ``resume``, ``speed`` {speed}, each
optionally with an ``id`` echoed in the ``ack`` or ``error``.

A frames message holds at most 512 rows (at high speeds the worker thins a batch evenly,
keeping the newest row; storage still gets every recorded row).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from server.schemas import GainsUpdate, Speed
from sim_core.simulate import COLUMNS

PROTOCOL_VERSION = 1

# close codes
CLOSE_NORMAL = 1000
CLOSE_TRY_AGAIN = 1013  # too slow: reconnect and you get the history again
CLOSE_BAD_VERSION = 4400
CLOSE_NOT_FOUND = 4404
CLOSE_TOO_MANY = 4429


# --- client -> server -------------------------------------------------------------------


class _ClientMsg(BaseModel):
    model_config = ConfigDict(extra="forbid")
    id: Annotated[str, Field(max_length=100)] | int | None = None


class SetGainsMsg(_ClientMsg):
    type: Literal["set_gains"]
    gains: GainsUpdate


class PauseMsg(_ClientMsg):
    type: Literal["pause"]


class ResumeMsg(_ClientMsg):
    type: Literal["resume"]


class SpeedMsg(_ClientMsg):
    type: Literal["speed"]
    speed: Speed


ClientMessage = Annotated[Union[SetGainsMsg, PauseMsg, ResumeMsg, SpeedMsg],
                          Field(discriminator="type")]
_client_adapter = TypeAdapter(ClientMessage)


def parse_client_message(text: str) -> SetGainsMsg | PauseMsg | ResumeMsg | SpeedMsg:
    """Validate one client message (raises ValueError or pydantic's ValidationError)."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc.msg} at position {exc.pos}") from None
    if not isinstance(obj, dict):
        raise ValueError("a message must be a JSON object with a \"type\"")
    return _client_adapter.validate_python(obj)


def describe_client_error(exc: Exception) -> list[str]:
    if isinstance(exc, ValidationError):
        from sim_core.errors import describe

        return describe(exc)
    return [str(exc)]


# --- server -> client -------------------------------------------------------------------


def clean(obj):
    """JSON-safe: NaN and infinities become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return clean(obj.item())
    return obj


def columns_json(rows: np.ndarray) -> dict[str, list]:
    """(n, len(COLUMNS)) -> {column: [values]}, non-finite values as null."""
    out = {}
    finite = bool(np.isfinite(rows).all())
    for j, name in enumerate(COLUMNS):
        col = rows[:, j].tolist()
        if not finite:
            col = [v if math.isfinite(v) else None for v in col]
        out[name] = col
    return out


@dataclass(eq=False)
class Message:
    """One outgoing message, shared by every subscriber of a run.

    Its JSON body is encoded once, on first use, however many clients it goes to; each
    connection only splices its own ``seq`` in front.
    """

    type: str
    run_id: str
    body: dict[str, Any] = field(default_factory=dict)
    rows: np.ndarray | None = None  # frames: (n, len(COLUMNS)) float64
    history: bool = False
    conflated: int = 0
    produced: float | None = None  # frames: unix time the worker released them
    t_sim: float | None = None
    final: bool = False  # the last message of the run (a final status)
    _text: str | None = field(default=None, repr=False)

    @property
    def is_frames(self) -> bool:
        return self.type == "frames"

    def to_dict(self) -> dict[str, Any]:
        """The message without ``seq`` (for in-process consumers)."""
        d: dict[str, Any] = {"type": self.type, "run_id": self.run_id}
        if self.is_frames:
            d.update(rows=int(len(self.rows)), history=self.history, conflated=self.conflated,
                     produced=self.produced, t_sim=self.t_sim, data=columns_json(self.rows))
        else:
            d.update(clean(self.body))
        return d

    def _tail(self) -> str:
        if self._text is None:
            d = self.to_dict()
            d.pop("type")
            d.pop("run_id")
            tail = json.dumps(d, separators=(",", ":"), allow_nan=False)
            self._text = tail[1:]  # without the opening brace
        return self._text

    def encode(self, seq: int) -> str:
        head = json.dumps({"type": self.type, "run_id": self.run_id, "seq": seq},
                          separators=(",", ":"))
        tail = self._tail()
        return head[:-1] + ("," + tail if tail != "}" else "}")


def frames_message(run_id: str, rows: np.ndarray, *, produced: float | None, t_sim: float | None,
                   history: bool = False, conflated: int = 0) -> Message:
    return Message("frames", run_id, rows=rows, history=history, conflated=conflated,
                   produced=produced, t_sim=t_sim)


def merge_frames(messages: list[Message], keep_rows: int) -> Message:
    """Conflate consecutive frames messages into one of at most ``keep_rows`` rows.

    Rows are kept evenly spaced in time and the newest row is always kept, so a slow client
    still sees the latest state; ``conflated`` counts what it missed.
    """
    rows = np.concatenate([m.rows for m in messages])
    missed = sum(m.conflated for m in messages)
    if len(rows) > keep_rows:
        idx = np.unique(np.linspace(0, len(rows) - 1, keep_rows).round().astype(int))
        missed += len(rows) - len(idx)
        rows = rows[idx]
    last = messages[-1]
    return frames_message(last.run_id, rows, produced=last.produced, t_sim=last.t_sim,
                          history=all(m.history for m in messages), conflated=missed)


def decimate(rows: np.ndarray, keep: int) -> np.ndarray:
    """At most ``keep`` rows, evenly spaced, first and last kept."""
    if len(rows) <= keep:
        return rows
    idx = np.unique(np.linspace(0, len(rows) - 1, keep).round().astype(int))
    return rows[idx]
