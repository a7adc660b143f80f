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
A client frame is checked the same way on every websocket of this server
(:func:`read_client_frame`): text, not binary; at most ``max_ws_message_bytes``; JSON.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from server.model import ControlKind, EndCause, EventView, GainsUpdate, RunStatus, RunView, Speed
from sim_core.errors import sentence
from sim_core.jsonsafe import json_safe
from sim_core.sampling import even_indices
from sim_core.simulate import COLUMNS

PROTOCOL_VERSION = 1

# close codes
CLOSE_NORMAL = 1000
CLOSE_INTERNAL = 1011  # the server could not serve the stream (its database failed)
CLOSE_TRY_AGAIN = 1013  # too slow: reconnect and you get the history again
CLOSE_BAD_VERSION = 4400
CLOSE_BAD_REQUEST = 4400  # the same code: a bad version or a path id that cannot be a run's
CLOSE_NOT_FOUND = 4404
CLOSE_TOO_MANY = 4429


class MessageType(StrEnum):
    HELLO = "hello"
    FRAMES = "frames"
    EVENT = "event"
    STATUS = "status"
    ACK = "ack"
    ERROR = "error"


# --- client -> server -------------------------------------------------------------------


class _ClientMsg(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    type: str
    id: Annotated[str, Field(max_length=100)] | int | None = None

    def control(self) -> tuple[ControlKind, Any]:
        """The run-service control this message asks for: (kind, payload)."""
        return ControlKind(self.type), None


class SetGainsMsg(_ClientMsg):
    type: Literal["set_gains"]
    gains: GainsUpdate

    def control(self) -> tuple[ControlKind, Any]:
        return ControlKind.SET_GAINS, self.gains.model_dump(exclude_none=True)


class PauseMsg(_ClientMsg):
    type: Literal["pause"]


class ResumeMsg(_ClientMsg):
    type: Literal["resume"]


class SpeedMsg(_ClientMsg):
    type: Literal["speed"]
    speed: Speed

    def control(self) -> tuple[ControlKind, Any]:
        return ControlKind.SPEED, self.speed


ClientMessage = Annotated[SetGainsMsg | PauseMsg | ResumeMsg | SpeedMsg, Field(discriminator="type")]
_client_adapter = TypeAdapter(ClientMessage)


@dataclass(frozen=True)
class ClientJSON:
    """A client frame that held JSON text: its value, as :func:`json.loads` gives it."""

    value: Any


@dataclass(frozen=True)
class RefusedFrame:
    """A client frame that is not a JSON message: what the ``error`` it gets says."""

    code: str
    message: str
    errors: list[str] = field(default_factory=list)


def read_client_frame(text: str | None, data: bytes | None, limit: int) -> ClientJSON | RefusedFrame:
    """The checks every websocket of this server makes on a client frame, in this order:
    text, not binary; at most ``limit`` bytes (UTF-8); JSON (:func:`load_client_json`).
    What the value must be is each stream's own business."""
    if text is None:
        size = len(data or b"")
        return RefusedFrame("invalid_message", f"messages are JSON text, not binary (got {size} bytes)")
    if len(text.encode(errors="surrogatepass")) > limit:
        return RefusedFrame("message_too_large", f"a message may have at most {limit} bytes")
    try:
        return ClientJSON(load_client_json(text))
    except ValueError as exc:
        return RefusedFrame("invalid_message", "the message was refused", [str(exc)])


def load_client_json(text: str) -> Any:
    """Parse a client's JSON text; every way it can fail is a ValueError with a sentence
    (nesting too deep for the parser included, which Python raises as RecursionError)."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc.msg} at position {exc.pos}") from None
    except RecursionError:
        raise ValueError("not accepted: the JSON is nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ValueError(f"not accepted: {str(exc).split(';')[0]}") from None


def parse_client_message(text: str) -> SetGainsMsg | PauseMsg | ResumeMsg | SpeedMsg:
    """Validate one client message (raises ValueError or pydantic's ValidationError, never
    anything else: every way a message can be wrong is a sentence for the client)."""
    return client_message(load_client_json(text))


def client_message(obj: Any) -> SetGainsMsg | PauseMsg | ResumeMsg | SpeedMsg:
    """Validate one parsed client message (raises as :func:`parse_client_message`)."""
    if not isinstance(obj, dict):
        raise ValueError('a message must be a JSON object with a "type"')
    if "type" not in obj:
        raise ValueError(f'a message must have a "type": one of {", ".join(map(repr, _TYPES))}')
    if not isinstance(obj["type"], str) or obj["type"] not in _TYPES:
        shown = json.dumps(obj["type"])[:40]
        raise ValueError(f"type: must be one of {', '.join(map(repr, _TYPES))} (got {shown})")
    try:
        return _client_adapter.validate_python(obj)
    except RecursionError:
        raise ValueError("not accepted: the JSON is nested too deeply") from None


_TYPES = tuple(str(k) for k in ControlKind)


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON (numbers must be finite)")


#: the labels pydantic puts in an error's location for the member of a union it tried
_UNION_MEMBER = re.compile(r"^(constrained-\w+|literal\[.*\]|int|float|str|bool|none)$")


def _client_loc(loc: tuple[int | str, ...]) -> str:
    """``speed.speed.constrained-float`` -> ``speed``: the field as the client spelt it,
    without the message's tag and the union members pydantic names."""
    parts = list(loc[1:] if loc and loc[0] in _TYPES else loc)
    return ".".join(str(p) for p in parts if not (isinstance(p, str) and _UNION_MEMBER.match(p)))


def describe_client_error(exc: Exception) -> list[str]:
    """One sentence per problem, each starting with the field it is about."""
    if isinstance(exc, ValidationError):
        out: list[str] = []
        for err in exc.errors():
            loc = _client_loc(tuple(err["loc"]))
            line = f"{loc}: {sentence(err)}" if loc else sentence(err)
            if line not in out:
                out.append(line)
        return out
    return [str(exc)]


# --- server -> client -------------------------------------------------------------------


class HelloPayload(BaseModel):
    """The first message of every stream: the run as it is now, and how its frames read."""

    protocol: int = PROTOCOL_VERSION
    status: RunStatus
    end_cause: EndCause | None
    reason: str | None
    scenario: dict[str, Any]
    name: str
    law: str
    columns: list[str] = Field(default_factory=lambda: list(COLUMNS))
    record_rate: float
    duration: float
    frame_rate: float
    speed: Speed
    paused: bool
    t: float
    group: str | None
    group_members: list[str]
    events: list[EventView]

    @classmethod
    def of(cls, view: RunView) -> HelloPayload:
        sc = view.scenario
        return cls(
            status=view.status,
            end_cause=view.end_cause,
            reason=view.reason,
            scenario=sc,
            name=view.name,
            law=view.law,
            record_rate=sc["record_rate"],
            duration=sc["duration"],
            frame_rate=view.progress.frame_rate,
            speed=view.progress.speed,
            paused=view.progress.paused,
            t=view.progress.t,
            group=view.group,
            group_members=view.group_members,
            events=view.events,
        )


class StatusPayload(BaseModel):
    """A status change; ``final`` on the last message of a run (then the stream ends)."""

    status: RunStatus
    end_cause: EndCause | None = None
    reason: str | None = None
    t: float
    metrics: dict[str, float | None] | None = None
    final: bool = False
    #: while queued: its place in line (1: next) and the seconds until it should start
    queue_position: int | None = None
    queue_wait_s: float | None = None


class EventPayload(BaseModel):
    event: EventView


class AckPayload(BaseModel):
    id: str | int
    applied: bool
    event: EventView | None = None


class ErrorPayload(BaseModel):
    code: str
    message: str
    errors: list[str] = Field(default_factory=list)
    id: str | int | None = None


Payload = HelloPayload | StatusPayload | EventPayload | AckPayload | ErrorPayload


def columns_json(rows: np.ndarray) -> dict[str, list[float | None]]:
    """(n, len(COLUMNS)) -> {column: [values]}, non-finite values as null."""
    out: dict[str, list[float | None]] = {}
    finite = bool(np.isfinite(rows).all())
    for j, name in enumerate(COLUMNS):
        col: list[float | None] = rows[:, j].tolist()
        if not finite:
            col = [v if v is not None and math.isfinite(v) else None for v in col]
        out[name] = col
    return out


@dataclass(eq=False)
class Message:
    """One outgoing message, shared by every subscriber of a run.

    A frames message carries ``rows``; every other kind carries a typed ``payload``. Its
    JSON body is encoded once, on first use, however many clients it goes to; each
    connection only splices its own ``seq`` in front.
    """

    type: MessageType
    run_id: str
    payload: Payload | None = None
    rows: np.ndarray | None = None  # frames: (n, len(COLUMNS)) float64
    history: bool = False
    conflated: int = 0
    produced: float | None = None  # frames: unix time the worker released them
    t_sim: float | None = None
    busy: bool = False  # frames: the worker could not keep the run's speed lately
    _text: str | None = field(default=None, repr=False)

    @property
    def is_frames(self) -> bool:
        return self.type is MessageType.FRAMES

    @property
    def final(self) -> bool:
        """The last message of the run (a final status)."""
        return isinstance(self.payload, StatusPayload) and self.payload.final

    @property
    def frame_rows(self) -> np.ndarray:
        assert self.rows is not None, "only a frames message has rows"
        return self.rows

    def to_dict(self) -> dict[str, Any]:
        """The message without ``seq`` (for in-process consumers and tests)."""
        d: dict[str, Any] = {"type": str(self.type), "run_id": self.run_id}
        if self.is_frames:
            rows = self.frame_rows
            d.update(
                rows=int(len(rows)),
                history=self.history,
                conflated=self.conflated,
                produced=self.produced,
                t_sim=self.t_sim,
                busy=self.busy,
                data=columns_json(rows),
            )
        elif self.payload is not None:
            d.update(json_safe(self.payload.model_dump(mode="json")))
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
        head = json.dumps({"type": str(self.type), "run_id": self.run_id, "seq": seq}, separators=(",", ":"))
        tail = self._tail()
        return head[:-1] + ("," + tail if tail != "}" else "}")


def hello_message(view: RunView) -> Message:
    return Message(MessageType.HELLO, view.id, HelloPayload.of(view))


def status_message(run_id: str, status: StatusPayload) -> Message:
    return Message(MessageType.STATUS, run_id, status)


def event_message(run_id: str, event: EventView) -> Message:
    return Message(MessageType.EVENT, run_id, EventPayload(event=event))


def error_message(
    run_id: str, code: str, message: str, errors: list[str] | None = None, msg_id: str | int | None = None
) -> Message:
    return Message(
        MessageType.ERROR, run_id, ErrorPayload(code=code, message=message, errors=errors or [], id=msg_id)
    )


def ack_message(run_id: str, msg_id: str | int, applied: bool, event: EventView | None) -> Message:
    return Message(MessageType.ACK, run_id, AckPayload(id=msg_id, applied=applied, event=event))


def frames_message(
    run_id: str,
    rows: np.ndarray,
    *,
    produced: float | None,
    t_sim: float | None,
    history: bool = False,
    conflated: int = 0,
    busy: bool = False,
) -> Message:
    return Message(
        MessageType.FRAMES,
        run_id,
        rows=rows,
        history=history,
        conflated=conflated,
        produced=produced,
        t_sim=t_sim,
        busy=busy,
    )


def merge_frames(messages: list[Message], keep_rows: int) -> Message:
    """Conflate consecutive frames messages into one of at most ``keep_rows`` rows.

    Rows are kept evenly spaced in time and the newest row is always kept, so a slow client
    still sees the latest state; ``conflated`` counts what it missed.
    """
    rows = np.concatenate([m.frame_rows for m in messages])
    missed = sum(m.conflated for m in messages)
    if len(rows) > keep_rows:
        idx = even_indices(len(rows), keep_rows)
        missed += len(rows) - len(idx)
        rows = rows[idx]
    last = messages[-1]
    return frames_message(
        last.run_id,
        rows,
        produced=last.produced,
        t_sim=last.t_sim,
        history=all(m.history for m in messages),
        conflated=missed,
        busy=last.busy,
    )
