"""The frame checks every websocket shares (server.protocol.read_client_frame), unit by unit.

The streams themselves are checked end to end in ``test_ws.py``, ``test_faults.py`` (runs)
and ``test_studies_api.py`` (studies and tunes)."""

from __future__ import annotations

import pytest

from server.protocol import ClientJSON, RefusedFrame, load_client_json, read_client_frame

LIMIT = 256


@pytest.mark.parametrize(("data", "size"), [(b"\x00\x01", 2), (b"", 0), (None, 0)])
def test_a_binary_frame_is_refused_with_its_size(data, size):
    got = read_client_frame(None, data, LIMIT)
    assert got == RefusedFrame("invalid_message", f"messages are JSON text, not binary (got {size} bytes)")


def test_the_size_limit_counts_utf8_bytes_and_allows_exactly_the_limit():
    at_limit = '"' + "x" * (LIMIT - 2) + '"'
    assert read_client_frame(at_limit, None, LIMIT) == ClientJSON("x" * (LIMIT - 2))
    over = '"' + "x" * (LIMIT - 1) + '"'
    assert read_client_frame(over, None, LIMIT) == RefusedFrame(
        "message_too_large", f"a message may have at most {LIMIT} bytes"
    )
    # 129 characters but 2 bytes of UTF-8 in each é: 256 + 2 bytes, over the limit
    wide = '"' + "é" * 128 + '"'
    assert len(wide) < LIMIT and isinstance(read_client_frame(wide, None, LIMIT), RefusedFrame)
    # a lone surrogate is counted, not an encoding error
    assert isinstance(read_client_frame('"\ud800"', None, LIMIT), ClientJSON)


def test_the_size_is_checked_before_the_json():
    got = read_client_frame("[" * (LIMIT + 1), None, LIMIT)
    assert isinstance(got, RefusedFrame) and got.code == "message_too_large"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[" * 1000 + "]" * 1000, "nested too deeply"),
        ("[" * 60_000, "nested too deeply"),  # never closed: the parser recurses all the same
        ('{"a":' * 1000 + "1" + "}" * 1000, "nested too deeply"),
        ("not json", "not JSON: Expecting value at position 0"),
        ("", "not JSON"),
        ("9" * 5000, "digits"),
        ("NaN", "NaN is not JSON"),
    ],
)
def test_text_that_is_not_json_is_refused_with_a_sentence(text, words):
    got = read_client_frame(text, None, 1 << 20)
    assert isinstance(got, RefusedFrame), got
    assert got.code == "invalid_message" and got.message == "the message was refused"
    assert len(got.errors) == 1 and words in got.errors[0], got.errors


@pytest.mark.parametrize("text", ["null", "[]", "0", '"cancel"', '{"type": "cancel"}'])
def test_any_json_value_is_handed_on_unjudged(text):
    got = read_client_frame(text, None, LIMIT)
    assert got == ClientJSON(load_client_json(text))


@pytest.mark.parametrize("text", ["[" * 100_000, '{"a":' * 100_000, "{", "-Infinity", "1" * 10_000])
def test_load_client_json_fails_with_a_value_error_only(text):
    """RecursionError and the like would end a reader that catches ValueError."""
    with pytest.raises(ValueError):
        load_client_json(text)
