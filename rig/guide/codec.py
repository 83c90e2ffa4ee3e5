"""GRBL 1.1 serial protocol, sans-IO: bytes in → events out, commands → bytes.

Facts (gnea/grbl doc/markdown/interface.md, jogging.md, realtime_cmds.md):
- Lines end in LF (CR also ends a line on GRBL, so "\\r\\n" would be *two* lines and
  earn two `ok`s: we send "\\n" only). GRBL replies CRLF.
- Every line sent gets exactly one `ok` or `error:N`. Pushed lines may arrive at any
  time: `ALARM:N`, `[MSG:...]` and other `[...]` feedback, `$n=value` settings,
  `>line:ok` startup lines, `<...>` status reports, and the banner
  `Grbl 1.1h ['$' for help]` after every power-up or reset.
- Real-time commands are single bytes, no newline, executed at once: `?` status,
  `!` feed hold, `~` resume, 0x18 soft reset, 0x85 jog cancel.

The parser never raises on input: anything it does not recognise becomes an
`Unknown` event, and a line that never ends is cut at `MAX_LINE` bytes, so line
noise after a reset or a baud mismatch cannot wedge or crash the driver.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from rig.guide.codes import alarm_meaning, error_meaning

# --- real-time bytes -------------------------------------------------------------------------

STATUS_QUERY = b"?"
FEED_HOLD = b"!"
CYCLE_START = b"~"
SOFT_RESET = b"\x18"
JOG_CANCEL = b"\x85"

REALTIME = frozenset({0x3F, 0x21, 0x7E, 0x18}) | frozenset(range(0x80, 0x100))

# GRBL's LINE_BUFFER_SIZE is 80 on the 328p (UNO); longer lines get error:11.
GRBL_LINE_MAX = 80
# Our receive-side guard: GRBL's longest pushed line ($I, [GC:...]) is well under this.
MAX_LINE = 256


# --- events ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ok:
    pass


@dataclass(frozen=True)
class Error:
    code: int

    @property
    def meaning(self) -> str:
        return error_meaning(self.code)


@dataclass(frozen=True)
class Alarm:
    code: int

    @property
    def meaning(self) -> str:
        return alarm_meaning(self.code)


@dataclass(frozen=True)
class Banner:
    version: str  # "1.1h"


@dataclass(frozen=True)
class Message:
    """`[MSG:text]`: non-queried feedback such as "Reset to continue"."""

    text: str


@dataclass(frozen=True)
class Feedback:
    """Other bracketed feedback: `[GC:...]`, `[HLP:...]`, `[VER:...]`, `[G54:...]`, ..."""

    kind: str
    text: str


@dataclass(frozen=True)
class Setting:
    number: int
    value: float


@dataclass(frozen=True)
class StartupBlock:
    """`$N0=G54`: a stored startup block, printed by `$N`."""

    index: int
    line: str


@dataclass(frozen=True)
class StartupLine:
    """`>G54G20:ok` (or `:error:N`): a startup block GRBL ran by itself; it is *not* a
    reply to anything we sent."""

    line: str
    result: str


@dataclass(frozen=True)
class Status:
    state: str  # Idle, Run, Hold, Jog, Alarm, Door, Check, Home, Sleep
    substate: int | None  # Hold:0 complete, Hold:1 decelerating, Door:n
    mpos: tuple[float, ...] | None  # machine position, when known
    wpos: tuple[float, ...] | None  # work position, when known
    feed: float | None  # mm/min
    spindle: float | None
    pins: str = ""  # Pn: triggered inputs, e.g. "Z"
    fields: dict[str, str] = field(default_factory=dict, compare=False)

    @property
    def z(self) -> float | None:
        """Machine Z, mm."""
        return self.mpos[2] if self.mpos is not None and len(self.mpos) >= 3 else None


@dataclass(frozen=True)
class Unknown:
    raw: bytes


Event = (
    Ok
    | Error
    | Alarm
    | Banner
    | Message
    | Feedback
    | Setting
    | StartupBlock
    | StartupLine
    | Status
    | Unknown
)

STATES = frozenset({"Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep"})

# The banner may share a line with reset noise, so it is searched, not matched.
_BANNER = re.compile(rb"Grbl (\d+\.\d+[a-zA-Z]?) \['\$' for help\]")
_ERROR = re.compile(r"error:(\d{1,3})")
_ALARM = re.compile(r"ALARM:(\d{1,3})")
_SETTING = re.compile(r"\$(\d{1,3})=(-?\d+(?:\.\d*)?)")
_STARTUP_BLOCK = re.compile(r"\$N(\d)=(.*)")
_NUM = re.compile(r"-?\d+(?:\.\d*)?")


def _floats(text: str) -> tuple[float, ...] | None:
    parts = text.split(",")
    if not parts or not all(_NUM.fullmatch(p) for p in parts):
        return None
    return tuple(float(p) for p in parts)


class GrblParser:
    """Feed received bytes, get events. Remembers the last work coordinate offset
    (`WCO:` appears only every 10-30 reports) to derive MPos when `$10` makes GRBL
    report WPos, since WPos = MPos - WCO."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._wco: tuple[float, ...] | None = None
        self._overflow = False

    def feed(self, data: bytes) -> list[Event]:
        events: list[Event] = []
        self._buf += data
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > MAX_LINE:
                    # A runaway line: report it once and keep only its tail's framing.
                    if not self._overflow:
                        events.append(Unknown(bytes(self._buf[:MAX_LINE])))
                    self._overflow = True
                    del self._buf[:-1]
                break
            raw = bytes(self._buf[:nl])
            del self._buf[: nl + 1]
            if self._overflow:
                self._overflow = False
                continue
            ev = self.parse_line(raw)
            if ev is not None:
                events.append(ev)
        return events

    def reset(self) -> None:
        """Forget partial input and the cached WCO (GRBL re-sends WCO after a reset)."""
        self._buf.clear()
        self._wco = None
        self._overflow = False

    def parse_line(self, raw: bytes) -> Event | None:
        raw = raw.strip(b"\r \t\x00")
        if not raw:
            return None
        m = _BANNER.search(raw)
        if m:
            return Banner(m.group(1).decode("ascii"))
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            return Unknown(raw)
        if not line.isprintable():
            return Unknown(raw)
        if line == "ok":
            return Ok()
        if m2 := _ERROR.fullmatch(line):
            return Error(int(m2.group(1)))
        if m2 := _ALARM.fullmatch(line):
            return Alarm(int(m2.group(1)))
        if line.startswith("<") and line.endswith(">"):
            return self._status(line[1:-1], raw)
        if line.startswith("[") and line.endswith("]"):
            kind, sep, text = line[1:-1].partition(":")
            if not sep:
                return Unknown(raw)
            if kind == "MSG":
                return Message(text)
            return Feedback(kind, text)
        if m2 := _SETTING.fullmatch(line):
            return Setting(int(m2.group(1)), float(m2.group(2)))
        if m2 := _STARTUP_BLOCK.fullmatch(line):
            return StartupBlock(int(m2.group(1)), m2.group(2))
        if line.startswith(">"):
            body = line[1:]
            if body.endswith(":ok"):
                return StartupLine(body[:-3], "ok")
            i = body.rfind(":error:")
            if i >= 0 and body[i + 7 :].isdigit():
                return StartupLine(body[:i], body[i + 1 :])
        return Unknown(raw)

    def _status(self, body: str, raw: bytes) -> Event:
        parts = body.split("|")
        head = parts[0]
        name, sep, sub = head.partition(":")
        if name not in STATES:
            return Unknown(raw)
        substate: int | None = None
        if sep:
            if not sub.isdigit():
                return Unknown(raw)
            substate = int(sub)
        fields: dict[str, str] = {}
        for p in parts[1:]:
            k, sep2, v = p.partition(":")
            if not sep2:
                return Unknown(raw)
            fields[k] = v
        mpos = wpos = None
        if "MPos" in fields:
            mpos = _floats(fields["MPos"])
            if mpos is None:
                return Unknown(raw)
        if "WPos" in fields:
            wpos = _floats(fields["WPos"])
            if wpos is None:
                return Unknown(raw)
        if "WCO" in fields:
            wco = _floats(fields["WCO"])
            if wco is None:
                return Unknown(raw)
            self._wco = wco
        if mpos is None and wpos is None:
            return Unknown(raw)  # interface.md: the position field is always present
        wco = self._wco
        if wco is not None and len(wco) >= 1:
            n = min(len(wco), len(mpos or wpos or ()))
            if mpos is None and wpos is not None:
                mpos = tuple(wpos[i] + wco[i] for i in range(n))
            elif wpos is None and mpos is not None:
                wpos = tuple(mpos[i] - wco[i] for i in range(n))
        feed = spindle = None
        if "FS" in fields:
            fs = _floats(fields["FS"])
            if fs is None or len(fs) != 2:
                return Unknown(raw)
            feed, spindle = fs
        elif "F" in fields:
            f = _floats(fields["F"])
            if f is None or len(f) != 1:
                return Unknown(raw)
            feed = f[0]
        return Status(
            state=name,
            substate=substate,
            mpos=mpos,
            wpos=wpos,
            feed=feed,
            spindle=spindle,
            pins=fields.get("Pn", ""),
            fields=fields,
        )


# --- commands ------------------------------------------------------------------------------------


class CommandError(ValueError):
    """A command we refuse to encode (it would confuse GRBL's line protocol)."""


def encode_line(line: str) -> bytes:
    """One command line → bytes with its LF. Refuses what would break the one-line,
    one-reply accounting: newlines, real-time characters (GRBL would act on them at
    once and strip them), non-ASCII, and lines over GRBL's 80-byte buffer."""
    if "\n" in line or "\r" in line:
        raise CommandError(f"GRBL command {line!r} contains a line break")
    try:
        data = line.encode("ascii")
    except UnicodeEncodeError:
        raise CommandError(f"GRBL command {line!r} is not ASCII") from None
    if any(b in REALTIME for b in data):
        raise CommandError(f"GRBL command {line!r} contains a real-time character (? ! ~)")
    if len(data) >= GRBL_LINE_MAX:
        raise CommandError(f"GRBL command {line!r} exceeds {GRBL_LINE_MAX - 1} characters")
    return data + b"\n"


def _num(v: float, what: str) -> str:
    if not math.isfinite(v):
        raise CommandError(f"{what} {v!r} is not a finite number")
    s = f"{v:.3f}"
    return "0.000" if s == "-0.000" else s


def move_line(z_mm: float, feed_mm_min: float) -> str:
    """Absolute feed move in machine coordinates: `G90 G21 G53 G1 Z-12.500 F1380.000`.
    G90/G21 are repeated on every line so a stray modal state (G91, G20 from a
    startup line or a user at a terminal) cannot turn a move into a crash; G53
    (non-modal, allowed with G0/G1) makes Z a machine position, so a work offset
    someone set with G10/G92 cannot shift the camera."""
    if feed_mm_min <= 0:
        raise CommandError(f"feed {feed_mm_min!r} mm/min must be positive")
    return f"G90 G21 G53 G1 Z{_num(z_mm, 'Z')} F{_num(feed_mm_min, 'feed')}"


def jog_line(z_mm: float, feed_mm_min: float) -> str:
    """Absolute machine-coordinate jog: `$J=G53 G90 G21 Z12.500 F1380.000` (jogging.md:
    feed is required and not modal; G53/G90/G21 apply to this command only)."""
    if feed_mm_min <= 0:
        raise CommandError(f"feed {feed_mm_min!r} mm/min must be positive")
    return f"$J=G53 G90 G21 Z{_num(z_mm, 'Z')} F{_num(feed_mm_min, 'feed')}"


def dwell_line(seconds: float) -> str:
    """`G4 P0.010`: its `ok` arrives only after every queued motion has finished,
    which is GRBL's documented way to wait for a move (`ok` alone means *queued*)."""
    if seconds < 0:
        raise CommandError(f"dwell {seconds!r} s must not be negative")
    return f"G4 P{_num(seconds, 'dwell')}"
