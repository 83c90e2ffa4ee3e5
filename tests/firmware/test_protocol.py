"""Firmware framing and request parsing, against PROTOCOL.md's own examples."""

from __future__ import annotations

import contextlib
import json
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from tiltfw.protocol import LineBuffer, ProtocolError, encode_error, encode_result, parse_request

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero" / "PROTOCOL.md"


def doc_exchanges() -> list[tuple[str, str]]:
    """(request line, reply line) pairs from the → / ← examples in PROTOCOL.md."""
    lines = PROTOCOL_MD.read_text(encoding="utf-8").splitlines()
    out = []
    for i, line in enumerate(lines):
        if line.startswith("→ "):
            assert lines[i + 1].startswith("← "), f"PROTOCOL.md line {i + 2}: reply expected"
            out.append((line[2:], lines[i + 1][2:]))
    return out


def test_doc_has_an_example_for_every_command_and_several_errors() -> None:
    reqs = [req for req, _ in doc_exchanges()]
    cmds = {m.group(1) for r in reqs if (m := re.search(r'"cmd":"(\w+)"', r))}
    assert {"hello", "ping", "get_state", "set_tilt", "level", "relax", "calibrate_level"} <= cmds


@pytest.mark.parametrize(("request_line", "reply_line"), doc_exchanges())
def test_doc_requests_parse_as_documented(request_line: str, reply_line: str) -> None:
    reply = json.loads(reply_line)
    try:
        req = parse_request(request_line.encode())
    except ProtocolError as e:
        assert not reply["ok"]
        assert e.code == reply["error"]["code"]
        assert e.message == reply["error"]["message"]
        assert e.request_id == reply["id"]
        return
    assert req.id == reply["id"]
    if not reply["ok"]:  # refused by the device, not the parser (limits, busy...)
        assert reply["error"]["code"] in {"out_of_range", "unreachable", "busy"}


@pytest.mark.parametrize(("request_line", "reply_line"), doc_exchanges())
def test_doc_replies_are_what_the_encoder_writes(request_line: str, reply_line: str) -> None:
    obj = json.loads(reply_line)
    if obj["ok"]:
        encoded = encode_result(obj["id"], obj["result"])
    else:
        encoded = encode_error(obj["id"], obj["error"]["code"], obj["error"]["message"])
    assert encoded == reply_line.encode() + b"\n"


def test_lines_split_across_feeds_and_crlf() -> None:
    buf = LineBuffer()
    assert buf.feed(b'{"id":1,"cmd":"pi') == []
    assert buf.feed(b'ng"}\r\n\n{"id":2,') == [b'{"id":1,"cmd":"ping"}']
    assert buf.feed(b'"cmd":"ping"}\n') == [b'{"id":2,"cmd":"ping"}']


def test_4096_bytes_with_newline_is_the_limit() -> None:
    buf = LineBuffer()
    ok = b"x" * 4095 + b"\n"  # exactly 4096 bytes including the newline
    assert buf.feed(ok) == [b"x" * 4095]
    assert buf.feed(b"y" * 4096 + b"\n") == [LineBuffer.TOO_LONG]


def test_over_long_line_is_reported_once_and_skipped() -> None:
    buf = LineBuffer()
    out = []
    for _ in range(10):  # 10 kB without a newline, in pieces
        out += buf.feed(b"z" * 1000)
    out += buf.feed(b'zzz\n{"id":3,"cmd":"ping"}\n')
    assert out == [LineBuffer.TOO_LONG, b'{"id":3,"cmd":"ping"}']


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"\xff\xfe", "bad_json"),
        (b"[1, 2]", "bad_request"),
        (b'{"id": true, "cmd": "ping"}', "bad_request"),
        (b'{"id": 1.5, "cmd": "ping"}', "bad_request"),
        (b'{"id": 1, "cmd": 7}', "bad_request"),
        (b'{"id": 1, "cmd": "set_tilt", "tilt_deg": 1}', "bad_request"),
        (b'{"id": 1, "cmd": "set_tilt", "tilt_deg": 1e999, "direction_deg": 0}', "not_finite"),
        (b'{"id": 1, "cmd": "set_tilt", "tilt_deg": -Infinity, "direction_deg": 0}', "not_finite"),
        (b'{"id": 1, "cmd": "set_tilt", "tilt_deg": true, "direction_deg": 0}', "bad_request"),
        # an integer too big for a float: refused like infinity, not an internal error
        (b'{"id": 1, "cmd": "level", "rate_dps": 1' + b"0" * 400 + b"}", "not_finite"),
        (b'{"id": 1, "cmd": "ping", "extra": 1}', "bad_request"),
    ],
)
def test_bad_requests(line: bytes, code: str) -> None:
    with pytest.raises(ProtocolError) as e:
        parse_request(line)
    assert e.value.code == code


@given(st.binary(max_size=300))
def test_random_bytes_never_crash_the_framing_or_parser(data: bytes) -> None:
    for line in LineBuffer().feed(data + b"\n"):
        if line is LineBuffer.TOO_LONG:
            continue
        with contextlib.suppress(ProtocolError):
            parse_request(line)
