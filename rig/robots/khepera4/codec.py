"""K-Team kh4server line protocol, sans-IO (facts: ../shared/hardware/khepera4.md;
K-Team `kh4server.c`).

A command is an upper-case letter, optional `,arg,...`, ended by `\\n` (or `\\r`),
at most ~80 characters. The reply is the lower-case letter and values, `\\r\\n`;
`$\\r\\n` means error. The server flushes its input before every reply, so a
second command sent before the first reply is simply lost: one command, one
reply, never pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.devices import DeviceError

MAX_LINE = 82  # kh4server's LineLength - 1: longer input is split into two commands
PULSES_PER_REV = 19456
WHEEL_DIAMETER_MM = 42.0
SPEED_UNIT_S = 0.01  # speed is in pulses per 10 ms (the PID period)
MAX_SPEED_UNITS = 1200  # ≈ 813 mm/s
OPEN_LOOP_FULL = 2940  # `L` at ±2940 is 100 % PWM
ERROR = "$"


class ProtocolError(DeviceError):
    """A reply that is not what the command calls for (including `$`)."""


def mm_per_pulse(wheel_diameter_mm: float = WHEEL_DIAMETER_MM) -> float:
    return math.pi * wheel_diameter_mm / PULSES_PER_REV  # 0.006782 mm for 42 mm


def mm_s_per_unit(wheel_diameter_mm: float = WHEEL_DIAMETER_MM) -> float:
    return mm_per_pulse(wheel_diameter_mm) / SPEED_UNIT_S  # 0.678 mm/s


def encode(letter: str, *args: int) -> bytes:
    if len(letter) != 1 or not ("A" <= letter <= "Z"):
        raise ValueError(f"a kh4server command is one upper-case letter, got {letter!r}")
    line = ",".join([letter, *(str(int(a)) for a in args)]).encode("ascii") + b"\n"
    if len(line) > MAX_LINE:
        raise ValueError(f"command of {len(line)} bytes exceeds kh4server's {MAX_LINE}")
    return line


@dataclass(frozen=True)
class Reply:
    letter: str
    fields: tuple[str, ...]

    def ints(self, count: int | None = None) -> tuple[int, ...]:
        try:
            values = tuple(int(f) for f in self.fields)
        except ValueError:
            raise ProtocolError(f"non-numeric reply {self.text()!r}") from None
        if count is not None and len(values) != count:
            raise ProtocolError(f"reply {self.text()!r} has {len(values)} values, not {count}")
        return values

    def text(self) -> str:
        return ",".join((self.letter, *self.fields))


def parse_reply(line: bytes) -> Reply | None:
    """One reply line → Reply; None for an empty line. Undecodable bytes raise."""
    try:
        text = line.decode("ascii").strip("\r\n")
    except UnicodeDecodeError:
        raise ProtocolError(f"non-ASCII bytes in a reply: {line[:40]!r}") from None
    if not text:
        return None
    letter, *fields = text.split(",")
    return Reply(letter, tuple(fields))


def expect(reply: Reply, command: bytes) -> Reply:
    """Check a reply answers `command`; `$` and wrong letters raise ProtocolError."""
    want = chr(command[0]).lower()
    sent = command.strip().decode("ascii", "replace")
    if reply.letter == ERROR:
        raise ProtocolError(f"kh4server answered $ (error) to {sent!r}")
    if reply.letter != want:
        raise ProtocolError(f"reply {reply.text()!r} does not answer {sent!r}")
    return reply


def is_reply_to(line: bytes, command: bytes) -> bool:
    """A cheap filter to skip banners and stale replies while waiting for ours."""
    want = chr(command[0]).lower().encode()
    return line[:1] in (want, ERROR.encode()) and (len(line) < 2 or line[1:2] in b",\r\n")
