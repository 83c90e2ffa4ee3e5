"""The wire protocol, sans I/O: JSON lines in, JSON lines out (see PROTOCOL.md).

`LineBuffer` frames a byte stream into lines of at most 4 KiB and recovers
from an over-long line by discarding up to the next newline, so one bad
client message never desynchronises the connection. `parse_request` turns a
line into a validated Request or raises ProtocolError carrying the error code.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, Union

MAX_LINE_BYTES = 4096  # including the trailing newline

RequestId = Union[int, str, None]

# Arguments each command accepts (beyond "id" and "cmd"): name -> required?
COMMANDS: dict[str, dict[str, bool]] = {
    "hello": {},
    "ping": {},
    "get_state": {},
    "set_tilt": {"tilt_deg": True, "direction_deg": True, "rate_dps": False, "heave_mm": False},
    "level": {"rate_dps": False},
    "relax": {},
    "calibrate_level": {},
    "auth": {"mac": True, "cnonce": True},
}
STRING_ARGS = frozenset({"mac", "cnonce"})  # the others are numbers
MAX_STRING_ARG = 128
CONTROL_COMMANDS = frozenset({"set_tilt", "level", "relax", "calibrate_level"})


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


class ErrorCode:
    BAD_JSON = "bad_json"
    LINE_TOO_LONG = "line_too_long"
    BAD_REQUEST = "bad_request"
    UNKNOWN_CMD = "unknown_cmd"
    NOT_FINITE = "not_finite"
    OUT_OF_RANGE = "out_of_range"
    UNREACHABLE = "unreachable"
    BUSY = "busy"
    CALIBRATING = "calibrating"
    CALIBRATION_FAILED = "calibration_failed"
    NO_IMU = "no_imu"
    SHUTTING_DOWN = "shutting_down"
    TOO_MANY_CLIENTS = "too_many_clients"
    UNAUTHORIZED = "unauthorized"
    IDLE = "idle"
    INTERNAL = "internal"


class ProtocolError(Exception):
    def __init__(self, code: str, message: str, request_id: RequestId = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.request_id = request_id


@dataclass(frozen=True)
class Request:
    id: RequestId
    cmd: str
    args: dict[str, Any]


class LineBuffer:
    """Feed bytes, get complete lines (without the newline) or over-length markers."""

    TOO_LONG = object()

    def __init__(self, max_line: int = MAX_LINE_BYTES) -> None:
        self._max = max_line
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[Any]:
        """Returns a list of `bytes` lines and `LineBuffer.TOO_LONG` markers (one per
        over-long line, reported as soon as it is known to be too long)."""
        out: list[Any] = []
        self._buf += data
        while True:
            nl = self._buf.find(b"\n")
            if self._discarding:
                if nl < 0:
                    self._buf.clear()
                    return out
                del self._buf[: nl + 1]
                self._discarding = False
                continue
            if nl < 0:
                if len(self._buf) >= self._max:
                    out.append(self.TOO_LONG)
                    self._buf.clear()
                    self._discarding = True
                return out
            if nl + 1 > self._max:
                out.append(self.TOO_LONG)
                del self._buf[: nl + 1]
                continue
            line = bytes(self._buf[:nl])
            del self._buf[: nl + 1]
            if line.strip():
                out.append(line.rstrip(b"\r"))


def parse_request(line: bytes) -> Request:
    if too_deep(line):
        raise ProtocolError(ErrorCode.BAD_REQUEST, f"JSON nested deeper than {MAX_DEPTH} levels")
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ProtocolError(ErrorCode.BAD_JSON, f"not a JSON object: {e}") from None
    except RecursionError:  # the depth check above should make this unreachable
        raise ProtocolError(ErrorCode.BAD_REQUEST, "JSON nested too deep") from None
    if not isinstance(obj, dict):
        raise ProtocolError(ErrorCode.BAD_REQUEST, "a request must be a JSON object")
    rid = obj.get("id")
    if (
        isinstance(rid, bool)
        or not isinstance(rid, (int, str))
        or (isinstance(rid, str) and len(rid) > 64)
    ):
        raise ProtocolError(
            ErrorCode.BAD_REQUEST, '"id" must be an integer or a string of up to 64 characters'
        )
    cmd = obj.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolError(ErrorCode.BAD_REQUEST, '"cmd" must be a string', rid)
    spec = COMMANDS.get(cmd)
    if spec is None:
        raise ProtocolError(
            ErrorCode.UNKNOWN_CMD, f"unknown cmd {cmd!r}; known: {', '.join(sorted(COMMANDS))}", rid
        )
    args = {k: v for k, v in obj.items() if k not in ("id", "cmd")}
    unknown = sorted(set(args) - set(spec))
    if unknown:
        allowed = ", ".join(sorted(spec)) or "none"
        raise ProtocolError(
            ErrorCode.BAD_REQUEST,
            f"{cmd}: unknown argument {unknown[0]!r} (allowed: {allowed})",
            rid,
        )
    for name, required in spec.items():
        if name not in args:
            if required:
                raise ProtocolError(ErrorCode.BAD_REQUEST, f"{cmd}: {name!r} is required", rid)
            continue
        v = args[name]
        if name in STRING_ARGS:
            if not isinstance(v, str) or not 0 < len(v) <= MAX_STRING_ARG or not v.isalnum():
                raise ProtocolError(
                    ErrorCode.BAD_REQUEST,
                    f"{cmd}: {name!r} must be a string of up to {MAX_STRING_ARG} letters/digits",
                    rid,
                )
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ProtocolError(ErrorCode.BAD_REQUEST, f"{cmd}: {name!r} must be a number", rid)
        try:
            f = float(v)  # a JSON integer of hundreds of digits does not fit a float
        except OverflowError:
            f = math.inf
        if not math.isfinite(f):
            raise ProtocolError(ErrorCode.NOT_FINITE, f"{cmd}: {name!r} must be finite", rid)
        args[name] = f
    return Request(rid, cmd, args)


def _dumps(obj: dict[str, Any]) -> bytes:
    # allow_nan=False: whatever we send must be valid JSON for any client.
    return (json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")


def encode_result(request_id: RequestId, result: dict[str, Any]) -> bytes:
    return _dumps({"id": request_id, "ok": True, "result": result})


def encode_error(request_id: RequestId, code: str, message: str) -> bytes:
    return _dumps({"id": request_id, "ok": False, "error": {"code": code, "message": message}})


def error_for(e: ProtocolError) -> tuple[RequestId, bytes]:
    return e.request_id, encode_error(e.request_id, e.code, e.message)
