"""A simulated GRBL 1.1 controller driving one Z axis, sans-IO.

`receive(bytes, now)` and `tick(now)` advance it; `take_output()` returns what it
would have printed. `rig.guide.emulator` puts it on a pty so the real driver
talks to it through pyserial, byte for byte as to an Arduino.

What is modelled, after gnea/grbl 1.1 (protocol.c, system.c, limits.c, the docs):
- boot: the banner `\\r\\nGrbl 1.1h ['$' for help]\\r\\n` after power-up (the UNO
  resets when the port opens) and after every soft reset; bytes that arrive while
  the bootloader runs are lost; with homing enabled ($22=1) it starts locked in
  Alarm with `[MSG:'$H'|'$X' to unlock]`, G-code gets `error:9` until `$X`/`$H`.
- one reply per line (CR and LF both end a line; an empty line gets `ok`); the
  pre-parser drops spaces and comments and upper-cases; lines ≥ 80 chars get error:11.
- G0/G1/G4/G20/G21/G53/G90/G91/G94/G17/G54, F, modal errors 1/2/20/21/22/25/28;
  `$$ $X $H $J= $G $I $N $ $n=val`; `$` commands that need Idle get error:8.
- motion in time: a planner of 15 blocks, each run as a trapezoid at $122
  acceleration capped by $112; consecutive blocks in the same direction blend
  without stopping (as GRBL's planner does for collinear blocks); a full planner
  delays the `ok` (flow control by reply); `G4` waits until motion has finished.
- real-time: `?` report (ignored while homing or in a critical alarm), `!` feed
  hold (Hold:1 → Hold:0; cancels a jog), `~` resume, 0x85 jog cancel, 0x18 reset
  (ALARM:3 if in motion, ALARM:6 while homing; position kept otherwise).
- soft limits ($20): a G-code target outside [-$132, 0] → `ALARM:2` +
  `[MSG:Reset to continue]`, then nothing but a reset is served; a jog target
  outside → `error:15`. Hard limits ($21) optional: leaving the physical travel →
  `ALARM:1`. Homing ($H): seek, pull-off, locate, pull-off; a missing switch →
  ALARM:9.
- machine space is GRBL's: [-$132, 0] after homing towards +Z (the default $23),
  and MPos counts from 0 wherever the carriage stood at power-up until then.
- `$n=val` as settings.c takes it: read_float numbers (no exponent), error:4 for a
  negative value, 3 for an unknown setting, 6 for $0 < 3, 10 for $20=1 without
  homing, 12 when $10x × $11x exceeds 30 kHz of steps; flags stored as 0/1, masks
  truncated, floats kept in single precision; $22=0 also clears $20. Settings live
  in the machine object, so they survive resets and re-opens like EEPROM.

Not modelled: X/Y motion (words accepted, position unchanged), arcs, probing,
spindle/coolant, overrides, $C check mode, $SLP, $RST, $Nn= lines, RX-buffer
overflow (the driver never streams past one outstanding line).
"""

from __future__ import annotations

import re
import struct
from collections import deque
from dataclasses import dataclass

VERSION = "1.1h"
BUILD = "20190825"
BANNER = f"\r\nGrbl {VERSION} ['$' for help]\r\n".encode("ascii")
PLANNER_BLOCKS = 15  # BLOCK_BUFFER_SIZE 16 on the 328p, one kept free
LINE_MAX = 80

# GRBL's own defaults (defaults.h, doc/markdown/interface.md) except the Z axis,
# set up like the rig's guide: 300 mm ball screw at ≈ 23 mm/s, homing towards +Z.
DEFAULT_SETTINGS: dict[int, float] = {
    0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
    20: 1, 21: 0, 22: 1, 23: 0, 24: 100.0, 25: 1380.0, 26: 250, 27: 1.000,
    30: 1000, 31: 0, 32: 0,
    100: 250.0, 101: 250.0, 102: 800.0,
    110: 500.0, 111: 500.0, 112: 1380.0,
    120: 10.0, 121: 10.0, 122: 100.0,
    130: 200.0, 131: 200.0, 132: 300.0,
}  # fmt: skip
_INT_SETTINGS = frozenset({0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32})
# settings.c: booleans stored as flag bits (any non-zero value is 1), and the
# non-axis settings kept as floats; the rest are truncated to integers.
_FLAG_SETTINGS = frozenset({4, 5, 6, 13, 20, 21, 22, 32})
_FLOAT_SETTINGS = frozenset({11, 12, 24, 25, 27, 30, 31})
MAX_STEP_RATE_HZ = 30_000
MAX_INT_DIGITS = 8  # nuts_bolts.h: digits read_float keeps; later ones are dropped

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")
_MOTION_STATES = frozenset({"Run", "Jog", "Home"})


@dataclass
class _Block:
    kind: str  # "line" | "jog" | "home"
    target: float  # machine Z, mm
    speed: float  # mm/s, already capped by $112


class GrblMachine:
    """One GRBL board on one Z axis. All times are seconds on a monotonic clock the
    caller supplies, so tests can drive it without sleeping."""

    def __init__(
        self,
        settings: dict[int, float] | None = None,
        *,
        start_z_mm: float | None = None,
        physical_travel_mm: float | None = None,
        boot_s: float = 0.05,
        now: float = 0.0,
    ) -> None:
        self.settings: dict[int, float] = dict(DEFAULT_SETTINGS)
        if settings:
            self.settings.update(settings)
        self.boot_s = boot_s
        # The physical carriage, in the frame GRBL's machine coordinates have after
        # homing: the +Z end is 0, the -Z end is -physical_travel.
        self.physical_travel_mm = (
            physical_travel_mm if physical_travel_mm is not None else self.settings[132]
        )
        self.p = -self.physical_travel_mm / 2 if start_z_mm is None else start_z_mm
        self.v = 0.0
        self.origin = self.p  # MPos = p - origin; power-up counts from wherever it stands
        self.switch_broken = False  # test hook: homing finds no switch → ALARM:9
        self._out = bytearray()
        self._now = now
        self._powered = False
        self._booting_until: float | None = None
        self.state = "Idle"
        self.hold_sub = 0
        self.critical = False
        self._stopping: str | None = None  # "hold" | "cancel" | "home-fail"
        self._planner: deque[_Block] = deque()
        self._rx = bytearray()
        self._rx_overflow = False
        self._pending: deque[str] = deque()
        self._blocked: tuple[str, float | None] | None = None  # ("dwell", until) | ("full", None)
        self._home_phase: list[_Block] = []
        self._home_final_mpos = 0.0
        self._dwell_s = 0.0
        self._reports = 0
        self._reset_modal()

    # --- I/O surface -------------------------------------------------------------------------

    def power_up(self, now: float) -> None:
        """Power-on or DTR reset: position counter restarts from 0 here; the banner
        follows once the bootloader has finished."""
        self._now = now
        self.origin = self.p
        self.v = 0.0
        self.critical = False
        self._stopping = None
        self._planner.clear()
        self._home_phase.clear()
        self.state = "Alarm" if self.settings[22] else "Idle"
        self._powered = False
        self._booting_until = now + self.boot_s
        self._rx.clear()
        self._pending.clear()
        self._blocked = None
        if self.boot_s <= 0:
            self._finish_boot()

    def receive(self, data: bytes, now: float) -> None:
        self.tick(now)
        if not self._powered:
            return  # the bootloader owns the UART; bytes are lost
        for b in data:
            self._rx_byte(b)
        self._run_parser()

    def tick(self, now: float) -> None:
        if self._booting_until is not None and now >= self._booting_until:
            self._finish_boot()
        dt = now - self._now
        self._now = max(self._now, now)
        # Integrate in ≤1 ms steps: fine enough that trapezoids land within microns.
        while dt > 1e-9:
            h = min(dt, 0.001)
            self._step(h)
            dt -= h
        self._run_parser()

    def take_output(self) -> bytes:
        out = bytes(self._out)
        self._out.clear()
        return out

    @property
    def mpos_z(self) -> float:
        return self.p - self.origin

    def hard_limit(self) -> None:
        """A limit switch closed (test hook, or the carriage left its travel)."""
        self._alarm(1, critical=True)

    # --- boot, reset, alarms -----------------------------------------------------------------

    def _finish_boot(self) -> None:
        self._booting_until = None
        self._powered = True
        self._banner()

    def _banner(self) -> None:
        self._out += BANNER
        self._reports = 0
        if self.state == "Alarm":
            self._say("[MSG:'$H'|'$X' to unlock]")

    def _say(self, line: str) -> None:
        self._out += line.encode("ascii") + b"\r\n"

    def _reset_modal(self) -> None:
        self.absolute = True
        self.inches = False
        self.motion = 0  # G0
        self.feed = 0.0  # mm/min
        self._planned: float | None = None  # parser position (end of the queue); None = machine

    def _planned_pos(self) -> float:
        return self.mpos_z if self._planned is None else self._planned

    def _soft_reset(self) -> None:
        moving = self.state in _MOTION_STATES or (self.state == "Hold" and self.hold_sub == 1)
        if self.state == "Home":
            self._alarm(6)
        elif moving and not self.critical:
            self._alarm(3)
        self.critical = False
        self.v = 0.0
        self._stopping = None
        self._planner.clear()
        self._home_phase.clear()
        self._pending.clear()
        self._rx.clear()
        self._blocked = None
        self._reset_modal()
        if self.state != "Alarm":
            self.state = "Idle"
        self._banner()

    def _alarm(self, code: int, critical: bool = False) -> None:
        self.v = 0.0
        self._stopping = None
        self._planner.clear()
        self._home_phase.clear()
        self._blocked = None
        self._planned = None
        self.state = "Alarm"
        self._say(f"ALARM:{code}")
        if critical:
            self.critical = True
            self._say("[MSG:Reset to continue]")

    # --- receiving ---------------------------------------------------------------------------

    def _rx_byte(self, b: int) -> None:
        if b == 0x18:
            self._soft_reset()
            return
        if self.critical:
            return  # only a reset is served after a hard/soft limit
        if b == 0x3F:  # ?
            if self.state != "Home":
                self._report()
            return
        if b == 0x21:  # !
            self._feed_hold()
            return
        if b == 0x7E:  # ~
            if self.state == "Hold" and self.hold_sub == 0:
                self.state = "Run" if self._planner else "Idle"
            return
        if b == 0x85:
            if self.state == "Jog" and self._stopping is None:
                self._stopping = "cancel"
            return
        if b >= 0x80:
            return  # overrides and coolant toggles: not modelled, accepted silently
        if b in (0x0A, 0x0D):
            line = self._rx.decode("ascii", "replace")
            self._rx.clear()
            if self._rx_overflow:
                self._rx_overflow = False
                self._pending.append("\x00overflow")
            else:
                self._pending.append(line)
            return
        if len(self._rx) >= LINE_MAX - 1:
            self._rx_overflow = True
            return
        self._rx.append(b)

    def _feed_hold(self) -> None:
        if self.state == "Jog":
            if self._stopping is None:
                self._stopping = "cancel"  # jogging.md: a feed hold cancels the jog
        elif self.state == "Run":
            self.state = "Hold"
            self.hold_sub = 1
            self._stopping = "hold"
        elif self.state == "Idle":
            self.state = "Hold"
            self.hold_sub = 0

    def _report(self) -> None:
        z = self.mpos_z
        state = f"Hold:{self.hold_sub}" if self.state == "Hold" else self.state
        mask = int(self.settings[10])
        pos = f"{0.0:.3f},{0.0:.3f},{z:.3f}"
        parts = [state, f"MPos:{pos}" if mask & 1 else f"WPos:{pos}"]
        if mask & 2:
            parts.append(f"Bf:{PLANNER_BLOCKS - len(self._planner)},128")
        parts.append(f"FS:{round(abs(self.v) * 60)},0")
        if self.settings[21] and self._at_end():
            parts.append("Pn:Z")
        # interface.md: WCO in the first report after a reset and every 10 (moving)
        # or 30 (idle) reports; overrides in the second report and every 10/20.
        moving = self.state in _MOTION_STATES
        if self._reports % (10 if moving else 30) == 0:
            parts.append("WCO:0.000,0.000,0.000")
        elif self._reports % (10 if moving else 20) == 1:
            parts.append("Ov:100,100,100")
        self._reports += 1
        self._out += ("<" + "|".join(parts) + ">\r\n").encode("ascii")

    def _at_end(self) -> bool:
        return self.p >= -1e-6 or self.p <= -self.physical_travel_mm + 1e-6

    # --- the line parser ---------------------------------------------------------------------

    def _run_parser(self) -> None:
        while self._powered and not self.critical:
            if self._blocked is not None and not self._unblock():
                return
            if not self._pending:
                return
            line = self._pending.popleft()
            self._execute(line)

    def _unblock(self) -> bool:
        assert self._blocked is not None
        kind, until = self._blocked
        if kind == "full":
            if len(self._planner) < PLANNER_BLOCKS:
                self._blocked = None
                self._say("ok")
                return True
            return False
        if kind == "home":
            return False
        # dwell: protocol_buffer_synchronize() first, then the timed wait
        if until is None:
            if self._planner or self.state in _MOTION_STATES:
                return False
            self._blocked = ("dwell", self._now + self._dwell_s)
            return False
        if self._now >= until:
            self._blocked = None
            self._say("ok")
            return True
        return False

    def _reply(self, code: int) -> None:
        self._say("ok" if code == 0 else f"error:{code}")

    def _execute(self, raw: str) -> None:
        if raw == "\x00overflow":
            self._reply(11)
            return
        line = _preparse(raw)
        if line is None:
            self._reply(1)
            return
        if not line:
            self._reply(0)
            return
        if line.startswith("$"):
            self._reply_or_block(self._system(line))
            return
        if self.state in ("Alarm", "Jog"):
            self._reply(9)
            return
        self._reply_or_block(self._gcode(line, jog=False))

    def _reply_or_block(self, code: int | None) -> None:
        if code is not None:
            self._reply(code)

    # --- $ commands --------------------------------------------------------------------------

    def _system(self, line: str) -> int | None:
        idle_or_alarm = self.state in ("Idle", "Alarm")
        if line == "$":
            self._say("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
            return 0
        if line == "$$":
            if self.state in ("Run", "Hold"):
                return 8
            for k in sorted(self.settings):
                v = self.settings[k]
                self._say(f"${k}={v:.0f}" if k in _INT_SETTINGS else f"${k}={v:.3f}")
            return 0
        if line == "$G":
            units = "G20" if self.inches else "G21"
            dist = "G90" if self.absolute else "G91"
            self._say(f"[GC:G{self.motion} G54 G17 {units} {dist} G94 M5 M9 T0 F{self.feed:g} S0]")
            return 0
        if line == "$I":
            self._say(f"[VER:{VERSION}.{BUILD}:]")
            self._say(f"[OPT:V,{PLANNER_BLOCKS},128]")
            return 0
        if line == "$N":
            self._say("$N0=")
            self._say("$N1=")
            return 0
        if line == "$#":
            for name in ("G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92"):
                self._say(f"[{name}:0.000,0.000,0.000]")
            self._say("[TLO:0.000]")
            self._say("[PRB:0.000,0.000,0.000:0]")
            return 0
        if line == "$X":
            if self.state == "Alarm":
                self._say("[MSG:Caution: Unlocked]")
                self.state = "Idle"
            return 0
        if line == "$H":
            if not self.settings[22]:
                return 5
            if not idle_or_alarm:
                return 8
            self._start_homing()
            return None
        if line.startswith("$J"):
            if not line.startswith("$J="):
                return 16
            if self.state not in ("Idle", "Jog"):
                return 8
            return self._gcode(line[3:], jog=True)
        if not idle_or_alarm:
            return 8
        if line[1:2].isalpha():
            return 3  # $C, $SLP, $RST=, $Nn=line: not modelled
        return self._store_setting(line)

    def _store_setting(self, line: str) -> int:
        """`$n=value`, as system_execute_line() and settings_store_global_setting()
        take it: both numbers read by GRBL's read_float (sign, digits, one point; no
        exponent), nothing may follow the value, n ≤ 255; then the per-setting rules."""
        param, i = _read_float(line, 1)
        if param is None:
            return 2
        if i >= len(line) or line[i] != "=":
            return 3
        value, j = _read_float(line, i + 1)
        if value is None:
            return 2
        if j != len(line) or param > 255:
            return 3
        key = int(param)  # GRBL casts the parameter to uint8_t
        if value < 0:
            return 4
        if key >= 100:
            if key not in self.settings or key % 10 > 2:
                return 3
            axis, kind = key % 10, key // 10 * 10
            # config.h MAX_STEP_RATE_HZ: steps/mm × max rate (mm/min) ≤ 30 kHz × 60
            other = self.settings[110 + axis] if kind == 100 else self.settings[100 + axis]
            if kind in (100, 110) and value * other > MAX_STEP_RATE_HZ * 60.0:
                return 12
            self.settings[key] = _float32(value)
            return 0
        if key not in self.settings:
            return 3
        ival = int(value) & 0xFF if key != 26 else int(value) & 0xFFFF
        if key == 0 and ival < 3:
            return 6
        if key in _FLOAT_SETTINGS:
            self.settings[key] = _float32(value)
        elif key in _FLAG_SETTINGS:
            if key == 20 and ival and not self.settings[22]:
                return 10
            self.settings[key] = 1.0 if ival else 0.0
            if key == 22 and not ival:
                self.settings[20] = 0.0  # "Force disable soft-limits."
        else:
            self.settings[key] = float(ival)
        return 0

    # --- G-code ------------------------------------------------------------------------------

    def _gcode(self, line: str, jog: bool) -> int | None:
        words: list[tuple[str, str]] = []
        i = 0
        while i < len(line):
            if not line[i].isalpha():
                return 1  # "Expected command letter"
            m = _NUMBER.match(line, i + 1)
            if m is None:
                return 2  # "Bad number format"
            words.append((line[i], m.group(0)))
            i = m.end()
        gs: list[float] = []
        values: dict[str, float] = {}
        for letter, num in words:
            v = float(num)
            if letter in "GM":
                if letter == "G":
                    gs.append(v)
                elif v not in (5, 9) or jog:
                    return 16 if jog else 20
                continue
            if letter in values:
                return 25
            values[letter] = v
        modal: dict[str, int | None] = {"motion": None, "dist": None, "units": None}
        machine = False
        dwell = False
        for g in gs:
            if g in (0, 1):
                group = "motion"
            elif g in (90, 91):
                group = "dist"
            elif g in (20, 21):
                group = "units"
            elif g == 53:
                machine = True
                continue
            elif g == 4 and not jog:
                dwell = True
                continue
            elif g in (17, 54, 94) and not jog:
                continue
            else:
                return 16 if jog else 20
            if jog and group == "motion":
                return 16
            if modal[group] is not None:
                return 21
            modal[group] = int(g)
        allowed = set("XYZF") | (set() if jog else set("PNST"))
        if set(values) - allowed:
            return 16 if jog else 20
        absolute = self.absolute if modal["dist"] is None else modal["dist"] == 90
        inches = self.inches if modal["units"] is None else modal["units"] == 20
        scale = 25.4 if inches else 1.0
        if dwell:
            if "P" not in values:
                return 28
            if values["P"] < 0:
                return 4
            self._dwell_s = values["P"]
            self._blocked = ("dwell", None)
            return None
        if jog:
            if "F" not in values:
                return 22
            if not {"X", "Y", "Z"} & set(values):
                return 26
        else:
            if modal["dist"] is not None:
                self.absolute = absolute
            if modal["units"] is not None:
                self.inches = inches
            if modal["motion"] is not None:
                self.motion = modal["motion"]
            if "F" in values:
                self.feed = values["F"] * scale
        if "Z" not in values:
            # X/Y-only motion: accepted, nothing moves on a Z-only guide.
            if not jog and self.motion == 1 and self.feed <= 0 and {"X", "Y"} & set(values):
                return 22
            return 0
        z = values["Z"] * scale
        target = z if (absolute or machine) else self._planned_pos() + z
        max_rate = self.settings[112] / 60.0
        if jog:
            speed = min(values["F"] * scale / 60.0, max_rate)
            if speed <= 0:
                return 22
        elif self.motion == 1:
            if self.feed <= 0:
                return 22
            speed = min(self.feed / 60.0, max_rate)
        else:
            speed = max_rate
        if self.settings[20] and not (-self.settings[132] - 1e-6 <= target <= 1e-6):
            if jog:
                return 15
            self._alarm(2, critical=True)
            return None
        self._planned = target
        # Blocks hold physical targets; the parser works in machine coordinates.
        self._planner.append(_Block("jog" if jog else "line", target + self.origin, speed))
        if jog:
            self.state = "Jog"
        elif self.state == "Idle":
            self.state = "Run"
        if len(self._planner) >= PLANNER_BLOCKS:
            self._blocked = ("full", None)
            return None
        return 0

    # --- homing ------------------------------------------------------------------------------

    def _start_homing(self) -> None:
        s = self.settings
        toward_minus = bool(int(s[23]) & 4)
        switch = -self.physical_travel_mm if toward_minus else 0.0
        sign = -1.0 if toward_minus else 1.0
        seek, locate, pull = s[25] / 60.0, s[24] / 60.0, s[27]
        search = 1.5 * s[132]
        self.state = "Home"
        self._blocked = ("home", None)
        if self.switch_broken or abs(switch - self.p) > search:
            end = self.p + sign * min(search, abs(switch - self.p) - 1e-3)
            self._home_phase = [_Block("home", end, seek), _Block("home-fail", end, seek)]
        else:
            self._home_phase = [
                _Block("home", switch, seek),
                _Block("home", switch - sign * pull, seek),
                _Block("home", switch, locate),
                _Block("home", switch - sign * pull, seek),
                _Block("home-done", switch - sign * pull, seek),
            ]
        self._home_final_mpos = (-s[132] + pull) if toward_minus else -pull

    def _homing_step(self, h: float) -> None:
        blk = self._home_phase[0]
        if blk.kind == "home-fail":
            # limits_go_home() raises the alarm and calls mc_reset(): GRBL re-inits,
            # so the banner follows the ALARM line.
            self._alarm(9)
            self._pending.clear()
            self._reset_modal()
            self._banner()
            return
        if blk.kind == "home-done":
            self._home_phase.clear()
            self.origin = self.p - self._home_final_mpos
            self.v = 0.0
            self._planned = None
            self.state = "Idle"
            self._blocked = None
            self._say("ok")
            return
        if self._advance(blk, h, next_block=None):
            self._home_phase.pop(0)

    # --- motion ------------------------------------------------------------------------------

    def _step(self, h: float) -> None:
        if self.state == "Home" and self._home_phase:
            self._homing_step(h)  # GRBL ignores hard limits while homing
            return
        if self._stopping is not None:
            self._brake(h)
            self._check_hard_limit()
            return
        if self.state not in ("Run", "Jog") or not self._planner:
            if self.state in ("Run", "Jog") and not self._planner:
                self.state = "Idle"
                self._planned = None
            return
        blk = self._planner[0]
        nxt = self._planner[1] if len(self._planner) > 1 else None
        if self._advance(blk, h, nxt):
            self._planner.popleft()
            if not self._planner:
                self.v = 0.0
                self.state = "Idle"
                self._planned = None
        self._check_hard_limit()

    def _brake(self, h: float) -> None:
        """Feed hold / jog cancel: decelerate along the path, never past the end of
        the queued motion (GRBL's hold plans a stop inside the planner's blocks)."""
        speed = max(0.0, abs(self.v) - self.settings[122] * h)
        direction = 1.0 if self.v >= 0 else -1.0
        step = speed * h
        while self._planner and step > 0:
            blk = self._planner[0]
            d = (blk.target - self.p) * direction
            if d > step:
                break
            self.p = blk.target
            step -= max(0.0, d)
            self._planner.popleft()
            nxt = self._planner[0] if self._planner else None
            if nxt is None or (nxt.target - self.p) * direction <= 0:
                speed = step = 0.0
        self.p += direction * step
        self.v = direction * speed
        if speed == 0.0:
            self._stopped()

    def _stopped(self) -> None:
        kind = self._stopping
        self._stopping = None
        self.v = 0.0
        if kind == "cancel":
            # Jog cancel: flush every queued jog, resync the parser, back to Idle.
            self._planner.clear()
            self._planned = None
            self.state = "Idle"
        elif kind == "hold":
            self.hold_sub = 0

    def _advance(self, blk: _Block, h: float, next_block: _Block | None) -> bool:
        """Move towards `blk.target` for `h` seconds; True when it is reached."""
        a = self.settings[122]
        d = blk.target - self.p
        if abs(d) < 1e-9:
            return True
        direction = 1.0 if d > 0 else -1.0
        speed = self.v * direction  # negative if moving the wrong way
        exit_speed = 0.0
        if next_block is not None and (next_block.target - blk.target) * direction > 0:
            exit_speed = min(blk.speed, next_block.speed)
        dist = abs(d)
        if speed < 0:
            speed = min(0.0, speed + a * h)  # brake the wrong-way motion first
        elif speed * speed - exit_speed * exit_speed >= 2 * a * max(0.0, dist - speed * h):
            speed = max(exit_speed, speed - a * h)
            if speed <= 0.0:
                # Stopped within a step of the target: land on it (error < a·h² ≈ µm).
                self.p = blk.target
                self.v = 0.0
                return True
        else:
            speed = min(blk.speed, speed + a * h)
        step = speed * h
        if step >= dist:
            self.p = blk.target
            self.v = direction * min(speed, exit_speed) if exit_speed > 0 else 0.0
            return True
        self.p += direction * step
        self.v = direction * speed
        return False

    def _check_hard_limit(self) -> None:
        if self.settings[21] and (self.p > 1e-6 or self.p < -self.physical_travel_mm - 1e-6):
            self.p = min(0.0, max(-self.physical_travel_mm, self.p))
            if not self.critical:
                self._alarm(1, critical=True)


def _preparse(raw: str) -> str | None:
    """GRBL's protocol_main_loop pre-parser: drop whitespace and control characters,
    `(comments)` and everything after `;`, upper-case letters. None = bad byte."""
    out: list[str] = []
    in_paren = False
    for ch in raw:
        if in_paren:
            if ch == ")":
                in_paren = False
            continue
        if ch == "(":
            in_paren = True
            continue
        if ch == ";":
            break
        if ch <= " " or ch == "\x7f":
            continue
        if ch == "\ufffd":
            return None
        out.append(ch.upper())
    return "".join(out)


def _read_float(text: str, i: int) -> tuple[float | None, int]:
    """nuts_bolts.c read_float(): optional sign, digits with at most one decimal
    point, at least one digit; digits past the eighth are dropped (the integer part
    keeps its magnitude). Returns the value and the index after it, or None."""
    start = i
    negative = False
    if i < len(text) and text[i] in "+-":
        negative = text[i] == "-"
        i += 1
    digits = 0
    intval = 0
    exp = 0
    decimal = False
    while i < len(text):
        ch = text[i]
        if ch.isdigit():
            digits += 1
            if digits <= MAX_INT_DIGITS:
                if decimal:
                    exp -= 1
                intval = intval * 10 + int(ch)
            elif not decimal:
                exp += 1
        elif ch == "." and not decimal:
            decimal = True
        else:
            break
        i += 1
    if digits == 0:
        return None, start
    value = intval * 10.0**exp
    return (-value if negative else value), i


def _float32(v: float) -> float:
    """GRBL keeps settings as AVR floats (IEEE single precision)."""
    return float(struct.unpack("<f", struct.pack("<f", v))[0])
