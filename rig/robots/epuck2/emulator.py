"""An e-puck2 that speaks the real bytes: binary/ASCII sercom on a pty (as the
Bluetooth /dev/rfcommN would), Wi-Fi packets on a TCP port (as the ESP32 would).

Behaviour copied from the firmware (Asercom2.c, socket_e-puck2.c), quirks included:
- the welcome banner; ASCII lines start after CR/LF skipping; unknown ASCII
  commands answer `z,Command not found`; unknown binary opcodes are ignored;
- a binary chain runs until 0x00 and its replies leave together after it;
- speeds are clamped at ±1100 steps/s and integrate into step counters that the
  binary protocol reports as wrapping int16 (ASCII `Q` gives the full count);
- Wi-Fi: nothing is sent before the first valid packet; one reply per packet;
  when five or more packets are queued only the newest is handled.
Knobs for tests: `mute`, `stall()`, `inject()`, `drop()`.

Programmatic use:

    emu = Epuck2Emulator()
    url = emu.serve_pty()        # "serial:///dev/pts/N": binary sercom
    url = emu.serve_tcp()        # "tcp://127.0.0.1:PORT": Wi-Fi packets
    ...
    emu.close()

Command line: `python -m rig.robots.epuck2.emulator [--pty] [--tcp [--port N]]`
prints the URLs and runs until Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rig.robots.emulator_base import EmulatorLinks
from rig.robots.epuck2 import codec
from rig.robots.epuck2.codec import Actuators, SensorBlock, WheelPair
from rig.transport import Transport, TransportError, TransportTimeout
from rig.transport.fd import open_pty
from rig.transport.tcp import TcpListener

VERSION_REPLY = b"v,Version 2.0 January 2018 GCtronic\r\nHW version: 1\r\n"


@dataclass
class SpeedChange:
    t: float
    left: int
    right: int


@dataclass
class Epuck2Model:
    """The robot's state. Speeds integrate into steps on every read of time."""

    now: Callable[[], float] = time.monotonic
    battery_raw: int = 3400  # ≈ 4.15 V
    proximity: list[int] = field(default_factory=lambda: [40, 38, 12, 9, 10, 11, 37, 41])
    selector: int = 3
    left: int = 0  # speeds in effect (clamped at ±1100, as the motor driver does)
    right: int = 0
    echo: tuple[int, int] = (0, 0)  # what `E`/0xBB report: the value as sent, unclamped
    leds: int = 0
    calibrations: int = 0
    speed_log: list[SpeedChange] = field(default_factory=list)
    # told (t, left, right steps/s) of every change of the speeds in effect: what moves
    # the robot in the emulated rig's twin world (rig.twin)
    on_speed: Callable[[float, int, int], None] | None = None
    set_commands: int = 0
    _pos: list[float] = field(default_factory=lambda: [0.0, 0.0])
    _t: float | None = None
    lock: threading.RLock = field(default_factory=threading.RLock)

    def _advance(self) -> None:
        t = self.now()
        if self._t is not None:
            dt = t - self._t
            self._pos[0] += self.left * dt
            self._pos[1] += self.right * dt
        self._t = t

    def set_speeds(self, left: int, right: int) -> None:
        clamp = codec.FIRMWARE_CLAMP_STEPS_S
        with self.lock:
            self._advance()
            self.set_commands += 1
            self.echo = (left, right)
            left, right = max(-clamp, min(clamp, left)), max(-clamp, min(clamp, right))
            changed = (left, right) != (self.left, self.right)
            if changed:
                self.speed_log.append(SpeedChange(self.now(), left, right))
            self.left, self.right = left, right
            if changed and self.on_speed is not None:
                self.on_speed(self._t if self._t is not None else self.now(), left, right)

    def set_steps(self, left: int, right: int) -> None:
        with self.lock:
            self._advance()
            self._pos = [float(left), float(right)]

    def steps(self) -> tuple[int, int]:
        """The full counts (the ASCII `Q` reply)."""
        with self.lock:
            self._advance()
            return math.floor(self._pos[0]), math.floor(self._pos[1])

    def steps16(self) -> WheelPair:
        """The binary counters: int16, wrapping."""
        left, right = self.steps()
        return WheelPair(_wrap16(left), _wrap16(right))

    def apply(self, block: Actuators) -> None:
        with self.lock:
            if block.calibrate_ir:
                self.calibrations += 1
            self.leds = block.leds
            if block.steps_mode:
                self.set_steps(block.left, block.right)
            else:
                self.set_speeds(block.left, block.right)

    def sensors(self, wifi: bool) -> SensorBlock:
        with self.lock:
            return SensorBlock(
                accel=(0, 0, 2048),
                acceleration=1.0,
                orientation=0.0,
                inclination=0.0,
                gyro=(0, 0, 0),
                magnetometer=(0.1, 0.2, 0.3),
                temperature=24,
                proximity=tuple(self.proximity),
                ambient=(3000,) * 8,
                tof_mm=120,
                microphones=(10, 11, 12, 13),
                steps=self.steps16(),
                battery_raw=self.battery_raw,
                sd_state=0,
                remote=(0, 0, 0),
                selector=self.selector if not wifi else 15,
                ground_proximity=(0, 0, 0),
                ground_ambient=(0, 0, 0),
                button=0 if wifi else None,
            )


def _wrap16(v: int) -> int:
    return (v + 0x8000) % 0x10000 - 0x8000


# Binary opcodes that take arguments, and how many bytes of them.
_ARGS = {
    codec.SET_SPEEDS: 4,
    codec.SET_STEPS: 4,
    codec.SET_ALL_ACTUATORS: codec.ACTUATOR_BLOCK,
    codec.binary_command("L"): 2,
    (-0xA) & 0xFF: 12,  # RGB LEDs
}


class SercomMachine:
    """Byte-level advanced sercom v2, as Asercom2.c runs it. `feed()` returns the
    bytes the robot sends back."""

    IDLE, SKIP, LINE, CHAIN, ARGS = range(5)

    def __init__(self, model: Epuck2Model) -> None:
        self.model = model
        self._state = self.IDLE
        self._line = bytearray()
        self._reply = bytearray()
        self._cmd = 0
        self._args = bytearray()

    def feed(self, data: bytes) -> bytes:
        out = bytearray()
        for b in data:
            out += self._byte(b)
        return bytes(out)

    def _byte(self, b: int) -> bytes:
        s = self._state
        if s == self.IDLE:
            if b == 0:
                return b""
            if b >= 0x80:
                return self._command(b)
            if b in (0x0D, 0x0A):
                self._state = self.SKIP
                return b""
            self._line = bytearray([b])
            self._state = self.LINE
            return b""
        if s == self.SKIP:  # firmware: while (c == '\n' || c == '\r') getchar(&c)
            if b in (0x0D, 0x0A):
                return b""
            self._line = bytearray([b])
            self._state = self.LINE
            return b""
        if s == self.LINE:
            if b in (0x0D, 0x0A):
                self._state = self.IDLE
                return self._ascii(bytes(self._line))
            self._line.append(b)
            return b""
        if s == self.ARGS:
            self._args.append(b)
            if len(self._args) == _ARGS[self._cmd]:
                self._run_binary(self._cmd, bytes(self._args))
                self._state = self.CHAIN
            return b""
        # CHAIN: the byte after a command is the next command, or 0x00 to end.
        if b == 0:
            self._state = self.IDLE
            out, self._reply = bytes(self._reply), bytearray()
            return out
        return self._command(b)

    def _command(self, b: int) -> bytes:
        if b in _ARGS:
            self._cmd = b
            self._args = bytearray()
            self._state = self.ARGS
        else:
            self._run_binary(b, b"")
            self._state = self.CHAIN
        return b""

    def _run_binary(self, cmd: int, args: bytes) -> None:
        m = self.model
        if cmd == codec.SET_SPEEDS:
            m.set_speeds(*struct.unpack("<hh", args))
        elif cmd == codec.SET_STEPS:
            m.set_steps(*struct.unpack("<hh", args))
        elif cmd == codec.SET_ALL_ACTUATORS:
            m.apply(Actuators.decode(args))
        elif cmd == codec.GET_SPEEDS:
            self._reply += struct.pack("<hh", *m.echo)
        elif cmd == codec.GET_STEPS:
            s = m.steps16()
            self._reply += struct.pack("<hh", s.left, s.right)
        elif cmd == codec.GET_PROXIMITY:
            self._reply += struct.pack("<8H", *m.proximity)
        elif cmd == codec.GET_BATTERY:
            self._reply += struct.pack("<H", m.battery_raw)
        elif cmd == codec.GET_ALL_SENSORS:
            self._reply += m.sensors(wifi=False).encode(wifi=False)
        # anything else: "silently ignored", as the firmware does

    def _ascii(self, line: bytes) -> bytes:
        text = line.decode("latin-1")
        letter = text[:1] if text[:1] in ("b", "g") else text[:1].upper()
        fields = text.split(",")[1:]
        m = self.model
        try:
            nums = [int(f) for f in fields]
        except ValueError:
            nums = []
        if letter == "V":
            return VERSION_REPLY
        if letter == "D" and len(nums) == 2:
            m.set_speeds(nums[0], nums[1])
            return b"d\r\n"
        if letter == "E":
            return f"e,{m.echo[0]},{m.echo[1]}\r\n".encode()
        if letter == "Q":
            left, right = m.steps()
            return f"q,{left},{right}\r\n".encode()
        if letter == "P" and len(nums) == 2:
            m.set_steps(nums[0], nums[1])
            return b"p\r\n"
        if letter == "N":
            return ("n," + ",".join(map(str, m.proximity)) + "\r\n").encode()
        if letter == "b":
            pct = max(0, min(100, round((m.battery_raw / 819.2 - 3.5) / 0.7 * 100)))
            return f"b,{m.battery_raw} ({pct}%)\r\n".encode()
        if letter == "S":
            m.set_speeds(0, 0)
            return b"s\r\n"
        if letter == "C":
            return f"c,{m.selector}\r\n".encode()
        if letter == "H":
            return b'\n"D,#,#"   Set motor speed left,right\r\n"V"       Version of SerCom\r\n'
        return codec.UNKNOWN_COMMAND


class WifiMachine:
    """Splits the PC → robot stream into 21-byte packets, resynchronising on the
    0x80 header, and answers a packet."""

    def __init__(self, model: Epuck2Model) -> None:
        self.model = model
        self._buf = bytearray()
        self.skipped = 0

    def packets(self, data: bytes) -> list[codec.WifiPacket]:
        self._buf += data
        out: list[codec.WifiPacket] = []
        while True:
            start = self._buf.find(bytes([codec.WIFI_HEADER]))
            if start < 0:
                self.skipped += len(self._buf)
                self._buf.clear()
                return out
            if start:
                self.skipped += start
                del self._buf[:start]
            if len(self._buf) < codec.WIFI_PACKET:
                return out
            raw = bytes(self._buf[: codec.WIFI_PACKET])
            try:
                pkt = codec.decode_wifi_packet(raw)
            except codec.ProtocolError:
                self.skipped += 1
                del self._buf[0]
                continue
            del self._buf[: codec.WIFI_PACKET]
            out.append(pkt)

    def answer(self, pkt: codec.WifiPacket) -> bytes:
        self.model.apply(pkt.block)
        out = bytearray()
        if pkt.image:
            out += bytes([codec.REPLY_IMAGE]) + _test_image()
        if pkt.sensors:
            out += bytes([codec.REPLY_SENSORS]) + self.model.sensors(wifi=True).encode(wifi=True)
        if not out:
            out += bytes([codec.REPLY_ACK])
        return bytes(out)


def _test_image() -> bytes:
    row = b"".join(struct.pack("<H", (x * 31 // 160) << 11) for x in range(160))
    return row * 120


QUEUE_KEEP_NEWEST = 5  # "if five or more commands queue unread, the robot keeps only the newest"


class Epuck2Emulator(EmulatorLinks):
    def __init__(self, model: Epuck2Model | None = None, banner: bool = True) -> None:
        super().__init__()
        self.model = model or Epuck2Model()
        self._banner = banner
        self.wifi_dropped_packets = 0

    def send_banner(self) -> None:
        self.inject(codec.BANNER)

    def attach(self, link: Transport, framing: str = "sercom") -> None:
        """Serve one already-connected link (a pty master, a socket, a mem end)."""
        if framing not in ("sercom", "wifi"):
            raise ValueError(f"framing must be 'sercom' or 'wifi', got {framing!r}")
        loop = self._serve_sercom if framing == "sercom" else self._serve_wifi
        self._serve(link, loop, name=f"epuck2-emu-{framing}")

    def serve_pty(self) -> str:
        """Binary/ASCII sercom on a new pty; returns the `serial://` URL to open."""
        pty = open_pty()
        self._ptys.append(pty)
        if self._banner:
            pty.master.write(codec.BANNER)  # as the robot prints it at boot
        self.attach(pty.master, "sercom")
        return pty.url

    def serve_tcp(self, host: str = "127.0.0.1", port: int = 0) -> str:
        """Wi-Fi packets on a TCP port (one client at a time, like the robot)."""
        listener = TcpListener(host, port)
        self._closers.append(listener.close)
        self._spawn(self._accept, listener, name="epuck2-emu-accept")
        return listener.url

    def _accept(self, listener: TcpListener) -> None:
        while not self._closing.is_set():
            conn = listener.accept(0.1)
            if conn is None:
                continue
            self.drop()  # the ESP32 serves one client: a new one replaces the old
            self.attach(conn, "wifi")

    def _serve_sercom(self, link: Transport) -> None:
        self.pump(link, SercomMachine(self.model).feed)

    def _serve_wifi(self, link: Transport) -> None:
        machine = WifiMachine(self.model)
        pending: list[codec.WifiPacket] = []
        while self.alive(link):
            try:
                pending += machine.packets(link.read(65536, 0.02))
            except TransportTimeout:
                pass
            except TransportError:
                return
            if self.stalled() or not pending:
                continue
            if self.mute:
                pending.clear()
                continue
            if len(pending) >= QUEUE_KEEP_NEWEST:
                self.wifi_dropped_packets += len(pending) - 1
                pending = pending[-1:]
            batch, pending = pending, []
            try:
                link.write(b"".join(machine.answer(p) for p in batch))
            except TransportError:
                return

    def __enter__(self) -> Epuck2Emulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Emulate an e-puck2 on a pty and/or a TCP port.")
    p.add_argument("--pty", action="store_true", help="binary sercom on a pty (Bluetooth)")
    p.add_argument("--tcp", action="store_true", help="Wi-Fi packets on a TCP port")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0, help="TCP port (0: any free one)")
    args = p.parse_args(argv)
    if not (args.pty or args.tcp):
        args.pty = args.tcp = True
    emu = Epuck2Emulator()
    try:
        if args.pty:
            print(emu.serve_pty(), flush=True)
        if args.tcp:
            print(emu.serve_tcp(args.host, args.port), flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return 0
    finally:
        emu.close()


if __name__ == "__main__":
    raise SystemExit(main())
