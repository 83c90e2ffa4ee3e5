"""A kh4server that speaks the real lines: on a pty (as Bluetooth /dev/rfcomm0 would),
or on stdin/stdout so it can be the far side of an SSH channel.

Behaviour copied from K-Team's kh4server.c: the startup printf banner, lines ended
by CR or LF and cut at 82 characters, empty lines ignored, `$` for unknown
commands and bad arguments, and the input flush before every reply (so a
pipelined second command is lost, as on the robot). Speed mode integrates
pulses/10 ms into 32-bit encoder counts.

Programmatic use:

    emu = Kh4Emulator()
    url = emu.serve_pty()            # "serial:///dev/pts/N"
    ...
    emu.close()

Over SSH (what the tests do against a real sshd on loopback):

    ssh://USER@127.0.0.1:PORT?command=/path/to/python%20-m%20rig.robots.khepera4.emulator%20--stdio

Command line: `python -m rig.robots.khepera4.emulator --pty` prints the URL and
runs until Ctrl-C; `--stdio` serves stdin/stdout until EOF. `--twin twin://HOST:PORT
--name NAME` moves the robot NAME of `rig emulate`'s twin world (docs/emulate.md)
from here, e.g. behind sshd.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rig.robots.emulator_base import EmulatorLinks
from rig.robots.khepera4 import codec
from rig.transport import Transport
from rig.transport.fd import open_pty, stdio_transport

BANNER = (
    b"Khepera4 server program (C) K-Team S.A\r\n"
    b"Init ok...\r\n"
    b"\r\nVersion = E, Revision = 1\r\n"
    b"\nParsing commands from serial port /dev/tty, baudrate 115200.\n"
    b"Push CTRL-C for quitting!\n"
)


@dataclass
class MotorChange:
    t: float
    mode: str  # "speed" | "open-loop" | "idle"
    left: int
    right: int


def _wrap32(v: int) -> int:
    return (v + 2**31) % 2**32 - 2**31


@dataclass
class Kh4Model:
    now: Callable[[], float] = time.monotonic
    battery_mv: int = 7650
    battery_pct: int = 83
    # 8 ring sensors (something close in front, at IR3) then 4 ground sensors.
    proximity: list[int] = field(
        default_factory=lambda: [30, 28, 25, 900, 27, 26, 31, 29, 600, 600, 600, 600]
    )
    mode: str = "idle"
    left: int = 0  # speed units (pulses / 10 ms)
    right: int = 0
    motor_log: list[MotorChange] = field(default_factory=list)
    # told (t, left, right speed units) of every change of the motors' speeds: what
    # moves the robot in the emulated rig's twin world (rig.twin)
    on_motor: Callable[[float, int, int], None] | None = None
    commands: int = 0
    refuse: set[str] = field(default_factory=set)  # letters answered with `$` (tests)
    _pos: list[float] = field(default_factory=lambda: [0.0, 0.0])
    _t: float | None = None
    lock: threading.RLock = field(default_factory=threading.RLock)

    def _advance(self) -> None:
        t = self.now()
        if self._t is not None:
            scale = (t - self._t) / codec.SPEED_UNIT_S
            self._pos[0] += self.left * scale
            self._pos[1] += self.right * scale
        self._t = t

    def set_motors(self, mode: str, left: int, right: int) -> None:
        with self.lock:
            self._advance()
            moved = (left, right) != (self.left, self.right)
            if (mode, left, right) != (self.mode, self.left, self.right):
                self.motor_log.append(MotorChange(self.now(), mode, left, right))
            self.mode, self.left, self.right = mode, left, right
            if moved and self.on_motor is not None:
                self.on_motor(self._t if self._t is not None else self.now(), left, right)

    def encoders(self) -> tuple[int, int]:
        with self.lock:
            self._advance()
            return _wrap32(math.floor(self._pos[0])), _wrap32(math.floor(self._pos[1]))

    def reset_encoders(self) -> None:
        with self.lock:
            self._advance()
            self._pos = [0.0, 0.0]


class Kh4Machine:
    """kh4server's command loop, sans-IO: `feed()` returns what it writes back."""

    def __init__(self, model: Kh4Model) -> None:
        self.model = model
        self._buf = bytearray()
        self.flushed = 0  # bytes thrown away by the flush-before-reply

    def feed(self, data: bytes) -> bytes:
        self._buf += data
        while True:
            line = self._take_line()
            if line is None:
                return b""
            if not line:
                continue  # readLine() == 0: nothing processed, nothing sent
            reply = self._process(line.decode("latin-1"))
            # com_send(): tcflush(TCIFLUSH) then write: all unread input is lost.
            self.flushed += len(self._buf)
            self._buf.clear()
            return reply

    def _take_line(self) -> bytes | None:
        for i, b in enumerate(self._buf):
            if b in (0x0D, 0x0A) or i == codec.MAX_LINE:
                line = bytes(self._buf[:i])
                del self._buf[: i + 1 if b in (0x0D, 0x0A) else i]
                return line
        return None

    def _process(self, line: str) -> bytes:
        m = self.model
        m.commands += 1
        if line[0] in m.refuse:
            return b"$\r\n"
        letter, args = line[0], [a for a in line[2:].split(",") if a] if len(line) > 2 else []
        try:
            nums = [int(a) for a in args]
        except ValueError:
            return b"$\r\n"

        def ok(text: str) -> bytes:
            return text.encode("ascii") + b"\r\n"

        if letter == "B":
            return ok("b,E,1")
        if letter == "D" and len(nums) == 2:
            m.set_motors("speed", *nums)
            return ok("d")
        if letter == "L" and len(nums) == 2:
            # Open loop: ±2940 is full PWM; 0,0 leaves the motors idle.
            if nums == [0, 0]:
                m.set_motors("idle", 0, 0)
            else:
                scale = codec.MAX_SPEED_UNITS / codec.OPEN_LOOP_FULL
                m.set_motors("open-loop", round(nums[0] * scale), round(nums[1] * scale))
            return ok("l")
        if letter == "E":
            return ok(f"e,{m.left},{m.right}")
        if letter == "R":
            left, right = m.encoders()
            return ok(f"r,{left},{right}")
        if letter == "I":
            m.reset_encoders()
            return ok("i")
        if letter == "N":
            return ok("n," + ",".join(map(str, m.proximity)))
        if letter == "V" and len(nums) == 1:
            if nums[0] == 0:
                return ok(f"v,{m.battery_mv}")
            if nums[0] == 5:
                return ok(f"v,{m.battery_pct}")
            return b"$\r\n"
        if letter == "M":
            m.set_motors("idle", 0, 0)
            return ok("m")
        return b"$\r\n"


class Kh4Emulator(EmulatorLinks):
    def __init__(self, model: Kh4Model | None = None, banner: bool = True) -> None:
        super().__init__()
        self.model = model or Kh4Model()
        self._banner = banner
        self.machines: list[Kh4Machine] = []

    def attach(self, link: Transport) -> None:
        """Serve one connected link (a pty master, stdin/stdout, a mem end)."""
        if self._banner:
            link.write(BANNER)  # kh4server's printf output, before it reads a command
        self._serve(link, self._loop, name="kh4-emu")

    def serve_pty(self) -> str:
        pty = open_pty()
        self._ptys.append(pty)
        self.attach(pty.master)
        return pty.url

    def serve_stdio(self) -> None:
        """Serve stdin/stdout until EOF (the SSH channel closing). Like kh4server on
        its tty, a terminal is put in canonical mode without echo or output
        processing, so `pty=1` SSH sessions see the same bytes as pipes."""
        if os.isatty(0):
            _kh4server_tty_mode(0)
        link = stdio_transport()
        self.attach(link)
        for th in self._threads:
            th.join()

    def _loop(self, link: Transport) -> None:
        machine = Kh4Machine(self.model)
        self.machines.append(machine)
        self.pump(link, machine.feed)

    def __enter__(self) -> Kh4Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _kh4server_tty_mode(fd: int) -> None:
    import termios

    attrs = termios.tcgetattr(fd)
    attrs[3] = termios.ICANON  # lflag, exactly as kh4server's com_connect()
    attrs[1] &= ~termios.OPOST  # oflag
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Emulate K-Team's kh4server on a pty or on stdio.")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--pty", action="store_true", help="serve on a new pty, print its URL")
    g.add_argument("--stdio", action="store_true", help="serve stdin/stdout (for SSH)")
    p.add_argument("--twin", help="report the wheel speeds to this twin world (rig emulate)")
    p.add_argument("--name", default="khepera", help="the robot's name in the config (--twin)")
    args = p.parse_args(argv)
    emu = Kh4Emulator()
    if args.twin:
        from rig.twin.bus import TwinPublisher
        from rig.twin.feeds import feed_khepera4

        feed_khepera4(emu.model, TwinPublisher(args.twin), args.name)
    try:
        if args.stdio:
            emu.serve_stdio()
            return 0
        print(emu.serve_pty(), flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        emu.close()
        sys.stdout.flush()


if __name__ == "__main__":
    raise SystemExit(main())
