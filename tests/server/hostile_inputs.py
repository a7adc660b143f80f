"""The hostile corpus: bad REST and websocket inputs, each with what its refusal must name.

A fixed list, built the same way every run (no randomness), so that a failure names the
case that failed and reruns it. ``{run}`` in a path stands for the id of a live run that the
test starts. ``names``: at least one of them must appear in the error (the field's path, or
the thing refused: the id, the limit, "JSON", "binary"...).

Kinds of input:

* REST bodies: every leaf of a Scenario overridden with values of the wrong type or out of
  range; the request's own fields (speed, frame_rate, paused, preset, overrides); bare
  Scenarios; bodies that are not JSON, not objects, nested 1000 deep, not finite.
* REST envelopes: content types, sizes (declared and chunked), query strings, path ids
  (long, odd characters, unknown) on every run endpoint, gains and speed bodies.
* websocket messages: not JSON, not objects, nested, huge numbers, NaN, wrong types for
  every field and every gain, binary frames, too large.
* websocket handshakes: bad protocol versions, ids too long, odd or unknown.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from sim_core.presets import load_preset, with_overrides
from sim_core.scenario import Gains

DEMO = "demo-sinusoid"
_UNSET: Any = object()


@dataclass(frozen=True)
class Rest:
    """One HTTP request that must be refused with a 4xx naming one of ``names``."""

    case: str
    method: str
    path: str
    names: tuple[str, ...]
    json: Any = _UNSET
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    params: dict[str, str] | None = None
    chunked: bool = False  # send ``content`` without a length, in chunks


@dataclass(frozen=True)
class WsMessage:
    """One message on an open run stream: an ``error`` naming one of ``names``, then the
    socket stays open and serves the next message."""

    case: str
    names: tuple[str, ...]
    text: str | None = None
    data: bytes | None = None


@dataclass(frozen=True)
class WsHandshake:
    """A connection that must get an ``error`` naming one of ``names``, then ``close_code``."""

    case: str
    path: str  # after the host, e.g. /ws/runs/{run}?v=abc
    names: tuple[str, ...]
    close_code: int


# --- REST: bodies of POST /api/runs ------------------------------------------------------------


def _leaves(data: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in data.items():
        if isinstance(v, dict):
            out += _leaves(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


#: values wrong for most fields: a wrong type, out of every bound, nested
_BAD_VALUES: list[tuple[str, Any]] = [
    ("object", {"x": 1}),
    ("huge", 1e308),
    ("-huge", -1e308),
    ("nested-list", [[["deep"]]]),
]


def _invalid(path: str, value: Any) -> bool:
    try:
        with_overrides(load_preset(DEMO), {path: value})
    except (ValidationError, ValueError):
        return True
    return False


def override_cases() -> list[Rest]:
    """Every leaf of the demo preset, overridden with each value it must refuse."""
    cases = []
    leaves = _leaves(load_preset(DEMO).model_dump(mode="json"))
    for path, _ in leaves:
        for label, value in _BAD_VALUES:
            if _invalid(path, value):
                cases.append(
                    Rest(
                        f"override {path}={label}",
                        "POST",
                        "/api/runs",
                        (path, path.rsplit(".", 1)[0]),  # a union's kind: its union is named
                        json={"preset": DEMO, "overrides": {path: value}},
                    )
                )
    return cases


def _post(case: str, body: Any, *names: str) -> Rest:
    return Rest(case, "POST", "/api/runs", names, json=body)


def create_cases() -> list[Rest]:
    cases = []
    for v in [0, -1, 0.05, 1e9, "fast", None, [], {}, "MAX", " max"]:
        cases.append(_post(f"speed={v!r}", {"preset": DEMO, "speed": v}, "speed"))
    for v in [0, 1e-9, 0.5, -1, 121, 1e9, "x", [], {}]:
        cases.append(_post(f"frame_rate={v!r}", {"preset": DEMO, "frame_rate": v}, "frame_rate"))
    for v in [2, [], {}, "maybe", "on/off"]:
        cases.append(_post(f"paused={v!r}", {"preset": DEMO, "paused": v}, "paused"))
    for v in ["nope", "", "../../etc/passwd", "x" * 10_000, "demo-sinusoid\x00", "DEMO-SINUSOID"]:
        cases.append(_post(f"preset={v[:30]!r}", {"preset": v}, "preset"))
    for v in [5, None, [], {}, True]:
        cases.append(_post(f"preset type {v!r}", {"preset": v}, "preset"))
    for v in [[], "duration=5", 5, None, True]:
        cases.append(_post(f"overrides type {v!r}", {"preset": DEMO, "overrides": v}, "overrides"))
    for k in ["", "nope", "duration.x", "controller.gains.K9", "controller..gains", ".duration", "x" * 500]:
        cases.append(_post(f"overrides key {k[:30]!r}", {"preset": DEMO, "overrides": {k: 1}}, "overrides"))
    cases += [
        _post("overrides of a subtree", {"preset": DEMO, "overrides": {"controller.gains": "x"}}, "gains"),
        _post("unknown field", {"preset": DEMO, "colour": "red"}, "colour"),
        _post("preset and scenario", {"preset": DEMO, "scenario": {}}, "preset", "scenario"),
        _post("scenario not an object", {"scenario": "demo"}, "scenario"),
        _post("scenario a list", {"scenario": [1, 2]}, "scenario"),
        _post("scenario with a bad field", {"scenario": {"duration": -1}}, "duration"),
        _post("scenario with an unknown field", {"scenario": {"wings": 2}}, "wings"),
    ]
    # bare Scenarios, one bad field each
    bare = {
        "duration": [0, -5, 3601, "long"],
        "record_rate": [0, 1e-9, 0.5, 1001],
        "name": ["n" * 101, 5],
        "description": ["d" * 4001],
        "vehicle": ["heavy", [1]],
        "reference": [{"kind": "spiral"}, {"kind": "circle", "radius": -1}, 3],
        "disturbance": [{"kind": "storm"}, "calm"],
        "controller": [{"law": "pid"}, {"gains": {"K2": 0}}],
        "initial": [{"eta": [1, 2]}, {"eta": ["a", 0, 0]}],
        "integrator": [{"method": "euler"}, {"rtol": 1}],
    }
    for k, values in bare.items():
        for v in values:
            cases.append(_post(f"bare {k}={json.dumps(v)[:30]}", {k: v}, k))
    # bodies that are not a JSON object
    raw = {
        "truncated": b'{"preset": "demo',
        "trailing comma": b'{"preset": "demo-sinusoid",}',
        "single quotes": b"{'preset': 'demo-sinusoid'}",
        "empty": b"",
        "whitespace": b"   ",
        "null": b"null",
        "number": b"42",
        "string": b'"demo-sinusoid"',
        "array": b"[1, 2]",
        "NaN speed": b'{"preset": "demo-sinusoid", "speed": NaN}',
        "Infinity speed": b'{"preset": "demo-sinusoid", "speed": Infinity}',
        "1e999 speed": b'{"preset": "demo-sinusoid", "speed": 1e999}',
        "nested 1000 deep": b"[" * 1000 + b"]" * 1000,
        "object nested 1000 deep": b'{"a":' * 1000 + b"1" + b"}" * 1000,
        "huge integer": b'{"preset": "demo-sinusoid", "speed": ' + b"9" * 5000 + b"}",
        "bad utf-8": b'{"preset": "\xff\xfe"}',
        "utf-16, bad preset": '{"preset": "nope"}'.encode("utf-16"),
        "NUL bytes": b'{"preset": "demo\x00"}\x00',
        "lone surrogate": b'{"preset": "\\ud800"}',
        "duplicate keys": b'{"preset": "demo-sinusoid", "preset": "nope"}',
    }
    for label, body in raw.items():
        cases.append(
            Rest(
                f"raw body: {label}",
                "POST",
                "/api/runs",
                ("body", "preset", "speed", "JSON", "json"),
                content=body,
                headers={"content-type": "application/json"},
            )
        )
    return cases


# --- REST: envelopes ---------------------------------------------------------------------------


def envelope_cases() -> list[Rest]:
    cases = []
    body = b'{"preset": "nope"}'
    for ctype in [
        "text/plain",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
        "application/xml",
        "application/json; charset=latin-1",
        "application/json; charset=bogus",
        "",
    ]:
        # not JSON: refused before the body is read (415 naming the content type, the
        # CSRF guard); a JSON one with an odd charset: the body's preset is refused
        cases.append(
            Rest(
                f"content-type {ctype!r}",
                "POST",
                "/api/runs",
                ("body", "preset") if ctype.startswith("application/json") else ("content-type",),
                content=body,
                headers={"content-type": ctype},
            )
        )
    cases.append(
        Rest(
            "form body",
            "POST",
            "/api/runs",
            ("content-type",),
            content=b"preset=demo-sinusoid",
            headers={"content-type": "application/x-www-form-urlencoded"},
        )
    )
    cases.append(
        Rest(
            "gzip that is not",
            "POST",
            "/api/runs",
            ("body", "preset"),
            content=body,
            headers={"content-type": "application/json", "content-encoding": "gzip"},
        )
    )
    big = b'{"preset": "' + b"x" * 2_000_000 + b'"}'
    for label, chunked in [("declared", False), ("chunked", True)]:
        cases.append(
            Rest(
                f"2 MB body, {label}",
                "POST",
                "/api/runs",
                ("max_request_bytes",),
                content=big,
                headers={"content-type": "application/json"},
                chunked=chunked,
            )
        )
    cases.append(
        Rest(
            "2 MB gains body, chunked",
            "POST",
            "/api/runs/{run}/gains",
            ("max_request_bytes",),
            content=b'{"K2": 1' + b"0" * 2_000_000 + b"}",
            headers={"content-type": "application/json"},
            chunked=True,
        )
    )
    # query strings of the history
    for name in ("offset", "limit"):
        for v in ["-1", "abc", "1e99", "1.5", "", "99999999999999999999", "0x10", "NaN"]:
            cases.append(Rest(f"?{name}={v}", "GET", "/api/runs", (name,), params={name: v}))
    cases.append(Rest("?limit=0", "GET", "/api/runs", ("limit",), params={"limit": "0"}))
    cases.append(Rest("?limit=501", "GET", "/api/runs", ("limit",), params={"limit": "501"}))
    cases.append(Rest("?offset=2e9", "GET", "/api/runs", ("offset",), params={"offset": str(2 * 10**9)}))
    # path ids on every run endpoint
    endpoints = [
        ("GET", ""),
        ("DELETE", ""),
        ("POST", "/pause"),
        ("POST", "/resume"),
        ("POST", "/gains"),
        ("POST", "/speed"),
        ("GET", "/data.csv"),
        ("GET", "/data.json"),
    ]
    bodies: dict[str, Any] = {"/gains": {"K2": 80}, "/speed": {"speed": 2}}
    ids = {
        "65 characters": "a" * 65,
        "5000 characters": "b" * 5000,
        "unknown": "nope",
        "NUL": "%00",
        "dot-dot": "..%2F..",  # not a run path once decoded: the 404 names the path
        "unicode": "%C3%BC" * 8,
        "quote": "%27%20OR%201%3D1",
        "space": "%20",
    }
    for method, suffix in endpoints:
        for label, rid in ids.items():
            names = ("run_id",) if len(rid) > 64 else ("no run with id", "not found: ")
            cases.append(
                Rest(
                    f"{method} {suffix or '/'} id {label}",
                    method,
                    f"/api/runs/{rid}{suffix}",
                    names,
                    json=bodies.get(suffix, _UNSET),
                )
            )
    for name in ["nope", "x" * 300, "%00", "..%2Fpresets"]:
        cases.append(
            Rest(
                f"preset named {name[:20]!r}",
                "GET",
                f"/api/presets/{name}",
                ("preset", "name", "not found: "),
            )
        )
    return cases


def control_cases() -> list[Rest]:
    """Gains and speed of a live run, each body refused."""
    cases = []
    gains_path = "/api/runs/{run}/gains"
    for gain in Gains.model_fields:
        for label, v in [("-1", -1), ("text", "x"), ("object", {"a": 1}), ("huge", 1e308)]:
            cases.append(Rest(f"gains {gain}={label}", "POST", gains_path, (gain,), json={gain: v}))
    cases += [
        Rest("gains unknown", "POST", gains_path, ("K9",), json={"K9": 1}),
        Rest("gains empty", "POST", gains_path, ("gain",), json={}),
        Rest("gains list", "POST", gains_path, ("body",), json=[1, 2]),
        Rest("gains string", "POST", gains_path, ("body",), json="K2=5"),
        Rest("gains null", "POST", gains_path, ("body",), json=None),
        Rest("gains K1 short", "POST", gains_path, ("K1",), json={"K1": [1]}),
        Rest("gains K1 long", "POST", gains_path, ("K1",), json={"K1": [1, 2, 3, 4]}),
        Rest(
            "gains K2 NaN",
            "POST",
            gains_path,
            ("K2",),
            content=b'{"K2": NaN}',
            headers={"content-type": "application/json"},
        ),
        Rest(
            "gains K2 1e999",
            "POST",
            gains_path,
            ("K2",),
            content=b'{"K2": 1e999}',
            headers={"content-type": "application/json"},
        ),
    ]
    speed_path = "/api/runs/{run}/speed"
    for v in [0, -1, 1e9, "fast", None, [], {}, "MAX", 1e308]:
        cases.append(Rest(f"speed body {v!r}", "POST", speed_path, ("speed",), json={"speed": v}))
    cases += [
        Rest("speed missing", "POST", speed_path, ("speed",), json={}),
        Rest("speed extra field", "POST", speed_path, ("extra",), json={"speed": 2, "extra": 1}),
        Rest("speed not an object", "POST", speed_path, ("body",), json=2),
    ]
    compare = "/api/compare"
    cases += [
        Rest("compare unknown preset", "POST", compare, ("preset",), json={"preset": "nope"}),
        Rest(
            "compare bad override",
            "POST",
            compare,
            ("duration",),
            json={"preset": DEMO, "overrides": {"duration": -1}},
        ),
        Rest(
            "compare frame_rate", "POST", compare, ("frame_rate",), json={"preset": DEMO, "frame_rate": 1e-9}
        ),
        Rest(
            "compare not JSON",
            "POST",
            compare,
            ("body", "JSON", "json"),
            content=b"{",
            headers={"content-type": "application/json"},
        ),
    ]
    return cases


def rest_corpus() -> list[Rest]:
    return override_cases() + create_cases() + envelope_cases() + control_cases()


# --- websocket ---------------------------------------------------------------------------------


def _msg(case: str, obj_or_text: Any, *names: str) -> WsMessage:
    text = obj_or_text if isinstance(obj_or_text, str) else json.dumps(obj_or_text)
    return WsMessage(f"message {case}", names, text=text)


def ws_message_corpus(max_bytes: int = 65536) -> list[WsMessage]:
    cases = [
        _msg("not JSON", "not json", "JSON"),
        _msg("empty", "", "JSON"),
        _msg("whitespace", "   ", "JSON"),
        _msg("truncated", '{"type": "pause"', "JSON"),
        _msg("single quotes", "{'type': 'pause'}", "JSON"),
        _msg("trailing comma", '{"type": "pause",}', "JSON"),
        _msg("BOM", "\ufeff" + '{"type": "pause"}', "JSON"),
        _msg("nested arrays 1000", "[" * 1000 + "]" * 1000, "nested"),
        _msg("nested objects 1000", '{"a":' * 1000 + "1" + "}" * 1000, "nested"),
        _msg("nested 30000", "[" * 30000 + "]" * 30000, "nested"),
        _msg(
            "nested gains",
            '{"type": "set_gains", "gains": ' + '{"a":' * 2000 + "1" + "}" * 2000 + "}",
            "nested",
        ),
        _msg("NaN", '{"type": "speed", "speed": NaN}', "NaN"),
        _msg("Infinity", '{"type": "speed", "speed": Infinity}', "Infinity"),
        _msg("1e999", '{"type": "speed", "speed": 1e999}', "speed"),
        _msg("huge integer id", '{"type": "pause", "id": ' + "9" * 5000 + "}", "digits"),
        _msg("huge integer gain", '{"type": "set_gains", "gains": {"K2": ' + "9" * 5000 + "}}", "digits"),
        _msg("too large", json.dumps({"type": "pause", "id": "x" * (max_bytes + 10)}), str(max_bytes)),
    ]
    for label, v in [
        ("null", None),
        ("number", 1),
        ("float", 1.5),
        ("string", "pause"),
        ("true", True),
        ("array", []),
        ("array of one", [{"type": "pause"}]),
    ]:
        cases.append(_msg(f"a JSON {label}", json.dumps(v), "JSON object"))
    for label, v in [
        ("missing", _UNSET),
        ("null", None),
        ("number", 5),
        ("list", ["pause"]),
        ("object", {"t": 1}),
        ("empty", ""),
        ("upper", "PAUSE"),
        ("unknown", "fly"),
        ("space", " pause"),
        ("hello", "hello"),
        ("ack", "ack"),
    ]:
        obj = {} if v is _UNSET else {"type": v}
        cases.append(_msg(f"type {label}", obj, "type"))
    for label, v in [
        ("list", [1]),
        ("object", {"a": 1}),
        ("101 chars", "i" * 101),
        ("float", 1.5),
        ("huge float", 1e308),
    ]:
        cases.append(_msg(f"id {label}", {"type": "set_gains", "gains": {"K2": 90}, "id": v}, "id"))
    for label, v in [
        ("0", 0),
        ("negative", -1),
        ("too fast", 1e9),
        ("text", "fast"),
        ("null", None),
        ("list", []),
        ("object", {}),
        ("MAX", "MAX"),
    ]:
        cases.append(_msg(f"speed {label}", {"type": "speed", "speed": v}, "speed"))
    cases.append(_msg("speed missing", {"type": "speed"}, "speed"))
    for label, v in [
        ("missing", _UNSET),
        ("null", None),
        ("list", []),
        ("string", "K2=5"),
        ("number", 5),
        ("empty", {}),
    ]:
        obj: dict[str, Any] = {"type": "set_gains"}
        if v is not _UNSET:
            obj["gains"] = v
        cases.append(_msg(f"gains {label}", obj, "gains", "gain"))
    for gain in Gains.model_fields:
        for label, v in [("-1", -1), ("text", "x"), ("object", {}), ("huge", 1e308)]:
            cases.append(_msg(f"gain {gain}={label}", {"type": "set_gains", "gains": {gain: v}}, gain))
    cases += [
        _msg("gain unknown", {"type": "set_gains", "gains": {"K9": 1}}, "K9"),
        _msg("K1 short", {"type": "set_gains", "gains": {"K1": [1]}}, "K1"),
        _msg("K1 nested", {"type": "set_gains", "gains": {"K1": [[1], [2], [3]]}}, "K1"),
        _msg("extra field on pause", {"type": "pause", "please": True}, "please"),
        _msg("extra field on set_gains", {"type": "set_gains", "gains": {"K2": 90}, "now": 1}, "now"),
        _msg("resume while running", {"type": "resume", "id": "r"}, "not paused"),
    ]
    for label, data in [
        ("binary JSON", b'{"type": "pause"}'),
        ("binary bad utf-8", b"\xff\xfe\xfd"),
        ("binary empty", b""),
        ("binary large", b"\x00" * 100_000),
    ]:
        cases.append(WsMessage(f"message {label}", ("binary",), data=data))
    return cases


def ws_handshake_corpus() -> list[WsHandshake]:
    cases = []
    for v in [
        "abc",
        "",
        "2",
        "0",
        "-1",
        "1.5",
        "1e3",
        "99999999999999999999",
        "%EF%BC%91",
        "v1",
        "%00",
        "1%201",
    ]:
        cases.append(WsHandshake(f"?v={v}", f"/ws/runs/{{run}}?v={v}", ("v:",), 4400))
    cases.append(WsHandshake("?v=2&v=3", "/ws/runs/{run}?v=2&v=3", ("v:",), 4400))
    for label, rid in [
        ("65 characters", "a" * 65),
        ("5000 characters", "b" * 5000),
        ("long unicode", "%C3%BC" * 65),
    ]:
        cases.append(WsHandshake(f"id {label}", f"/ws/runs/{rid}", ("run_id",), 4400))
    for label, rid in [
        ("unknown", "nope"),
        ("NUL", "%00"),
        ("quote", "%27"),
        ("space", "%20"),
        ("unicode", "%C3%BC"),
    ]:
        cases.append(WsHandshake(f"id {label}", f"/ws/runs/{rid}", ("no run with id",), 4404))
    return cases
