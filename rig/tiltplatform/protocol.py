"""The PC side of the tilt firmware's JSON-lines protocol, sans I/O.

The firmware has its own copy of the framing on purpose: it must run on the
Pi without this package. Both are tested against the examples in
firmware/pi_zero/PROTOCOL.md, which is the contract.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

MAX_LINE_BYTES = 4096


MAX_DEPTH = 32  # legitimate messages nest 3 deep; json's recursive parser dies near 1000


def too_deep(line: bytes, limit: int = MAX_DEPTH) -> bool:
    """Does the JSON text nest arrays/objects deeper than `limit`? Checked before
    parsing, since Python's json parser recurses and a line of 4 KiB of `[` is
    enough to exhaust the stack. Cheap for real traffic: only a line holding more
    than `limit` brackets is scanned."""
    if line.count(b"[") + line.count(b"{") <= limit:
        return False
    depth = 0
    in_string = escaped = False
    for c in line:
        if in_string:
            if escaped:
                escaped = False
            elif c == 0x5C:  # backslash
                escaped = True
            elif c == 0x22:  # quote
                in_string = False
        elif c == 0x22:
            in_string = True
        elif c in (0x5B, 0x7B):
            depth += 1
            if depth > limit:
                return True
        elif c in (0x5D, 0x7D):
            depth -= 1
    return False


class ReplyError(ValueError):
    """A line from the firmware that is not a well-formed reply."""


@dataclass(frozen=True)
class Reply:
    id: int | str | None
    ok: bool
    result: dict[str, Any]
    code: str = ""  # error code when not ok
    message: str = ""


def encode_request(request_id: int, cmd: str, **args: float) -> bytes:
    """One request line. Non-finite numbers are refused here: JSON has no NaN and
    the firmware would refuse it anyway."""
    for name, value in args.items():
        if not math.isfinite(value):
            raise ValueError(f"{cmd}: {name} must be finite, got {value!r}")
    obj: dict[str, Any] = {"id": request_id, "cmd": cmd, **args}
    line = (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
    if len(line) > MAX_LINE_BYTES:
        raise ValueError(
            f"request of {len(line)} bytes exceeds the {MAX_LINE_BYTES}-byte line limit"
        )
    return line


def encode_auth(request_id: int, mac: str, cnonce: str) -> bytes:
    """The `auth` request of the challenge-response (PROTOCOL.md, Exposure)."""
    obj = {"id": request_id, "cmd": "auth", "mac": mac, "cnonce": cnonce}
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode("ascii")


def decode_reply(line: bytes) -> Reply:
    if too_deep(line):
        raise ReplyError(f"reply nested deeper than {MAX_DEPTH} levels: {line[:40]!r}...")
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ReplyError(f"not JSON: {line[:120]!r} ({e})") from None
    except RecursionError:
        raise ReplyError(f"reply nested too deep: {line[:40]!r}...") from None
    if not isinstance(obj, dict) or "id" not in obj or not isinstance(obj.get("ok"), bool):
        raise ReplyError(f"not a reply object: {line[:120]!r}")
    if obj["ok"]:
        result = obj.get("result")
        if not isinstance(result, dict):
            raise ReplyError(f"ok reply without a result object: {line[:120]!r}")
        return Reply(obj["id"], True, result)
    err = obj.get("error")
    if not isinstance(err, dict) or not isinstance(err.get("code"), str):
        raise ReplyError(f"error reply without an error code: {line[:120]!r}")
    return Reply(obj["id"], False, {}, err["code"], str(err.get("message", "")))


class LineSplitter:
    """Bytes in, complete lines out. A firmware line longer than the limit means the
    stream is not what we think it is: raise rather than buffer without bound."""

    def __init__(self, max_line: int = MAX_LINE_BYTES) -> None:
        self._buf = bytearray()
        self._max = max_line

    def feed(self, data: bytes) -> list[bytes]:
        self._buf += data
        lines = []
        while (nl := self._buf.find(b"\n")) >= 0:
            line = bytes(self._buf[:nl]).rstrip(b"\r")
            del self._buf[: nl + 1]
            if line.strip():
                lines.append(line)
        if len(self._buf) >= self._max:
            raise ReplyError(f"firmware sent a line longer than {self._max} bytes")
        return lines
