"""The PC codec against PROTOCOL.md's example lines (the contract)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.tiltplatform.protocol import (
    LineSplitter,
    ReplyError,
    decode_reply,
    encode_auth,
    encode_request,
)

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero" / "PROTOCOL.md"


def doc_lines(prefix: str) -> list[str]:
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    return [line[2:] for line in text.splitlines() if line.startswith(prefix)]


@pytest.mark.parametrize("line", doc_lines("← "))
def test_every_documented_reply_decodes(line: str) -> None:
    obj = json.loads(line)
    reply = decode_reply(line.encode())
    assert reply.id == obj["id"] and reply.ok == obj["ok"]
    if reply.ok:
        assert reply.result == obj["result"]
    else:
        assert (reply.code, reply.message) == (obj["error"]["code"], obj["error"]["message"])


def client_requests() -> list[str]:
    """The documented requests a well-behaved client could send (not the NaN or
    missing-id examples of what the firmware refuses)."""
    out = []
    for line in doc_lines("→ "):
        obj = json.loads(line)  # NaN parses; the client never sends it
        args = [v for k, v in obj.items() if k not in ("id", "cmd")]
        if isinstance(obj.get("id"), int) and all(v == v for v in args):
            out.append(line)
    return out


@pytest.mark.parametrize("line", client_requests())
def test_documented_requests_are_what_the_encoder_writes(line: str) -> None:
    obj = json.loads(line)
    args = {k: v for k, v in obj.items() if k not in ("id", "cmd")}
    if obj["cmd"] == "auth":  # the one command with string arguments
        assert encode_auth(obj["id"], obj["mac"], obj["cnonce"]) == line.encode() + b"\n"
        return
    assert encode_request(obj["id"], obj["cmd"], **args) == line.encode() + b"\n"


def test_encoder_refuses_what_json_cannot_carry() -> None:
    with pytest.raises(ValueError, match="finite"):
        encode_request(1, "set_tilt", tilt_deg=float("nan"), direction_deg=0.0)
    with pytest.raises(ValueError, match="line limit"):
        encode_request(1, "ping", **{f"a{i}": 1.0 for i in range(600)})


@pytest.mark.parametrize(
    "line",
    [b"nope", b"[]", b'{"id":1}', b'{"id":1,"ok":true}', b'{"id":1,"ok":false,"error":{}}'],
)
def test_malformed_replies(line: bytes) -> None:
    with pytest.raises(ReplyError):
        decode_reply(line)


def test_splitter() -> None:
    s = LineSplitter()
    assert s.feed(b'{"id":1,"ok":tr') == []
    assert s.feed(b'ue,"result":{}}\r\n{"id":2') == [b'{"id":1,"ok":true,"result":{}}']
    with pytest.raises(ReplyError, match="longer than"):
        s.feed(b"x" * 5000)


@given(st.binary(max_size=200))
def test_random_bytes_raise_only_reply_errors(data: bytes) -> None:
    with contextlib.suppress(ReplyError):
        for line in LineSplitter().feed(data + b"\n"):
            decode_reply(line)
