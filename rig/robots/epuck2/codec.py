"""E-puck2 wire protocols, sans-IO: bytes in, values out, no sockets, no threads.

Two framings of one command set (facts: ../shared/hardware/epuck2.md; firmware
e-puck2_main-processor `src/epuck1x/Asercom2.c`, Wi-Fi `socket_e-puck2.c`):

* **Advanced sercom v2 (serial / Bluetooth RFCOMM)**. Binary: each command is the
  negated ASCII letter, `(-ord(c)) & 0xFF`, followed by little-endian arguments;
  commands chain and the chain ends with `0x00`; the replies of the whole chain
  come back together, unframed, after the terminator, so the reader must know
  their sizes from the commands it sent. ASCII: `L,a,b\\r` → `l,...\\r\\n`; used here
  only to drain the welcome banner and check the version (`V`).
* **Wi-Fi (TCP port 1000)**: 21-byte packets `0x80, request, 19-byte actuator
  block`, one reply per packet: `0x01`+38,400 image bytes, `0x02`+104 sensor bytes,
  or `0x03` (acknowledgement) when nothing was requested.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

from rig.devices import DeviceError


class ProtocolError(DeviceError):
    """Bytes that cannot be what the protocol says comes next."""


def binary_command(letter: str) -> int:
    """The binary opcode of an ASCII command letter: its negated code."""
    return (-ord(letter)) & 0xFF


SET_SPEEDS = 0xBC  # 'D'
GET_SPEEDS = 0xBB  # 'E'
SET_STEPS = 0xB0  # 'P'
GET_STEPS = 0xAF  # 'Q'
GET_PROXIMITY = 0xB2  # 'N'
GET_BATTERY = 0x9E  # 'b'
GET_ALL_SENSORS = 0xF8  # -8
SET_ALL_ACTUATORS = 0xF7  # -9
TERMINATOR = 0x00

STEPS_PER_REV = 1000
SPEED_LIMIT_STEPS_S = 1000  # what to command; the firmware itself clamps at ±1100
FIRMWARE_CLAMP_STEPS_S = 1100
BATTERY_RAW_PER_VOLT = 819.2

SENSOR_BLOCK_SERIAL = 103
SENSOR_BLOCK_WIFI = 104
ACTUATOR_BLOCK = 19
WIFI_PACKET = 21
WIFI_HEADER = 0x80
REQUEST_IMAGE = 0x01
REQUEST_SENSORS = 0x02
REPLY_IMAGE = 0x01
REPLY_SENSORS = 0x02
REPLY_ACK = 0x03
IMAGE_BYTES = 160 * 120 * 2  # RGB565

_INT16 = (-32768, 32767)


def _check_int16(name: str, v: int) -> int:
    if not isinstance(v, int) or not _INT16[0] <= v <= _INT16[1]:
        raise ValueError(f"{name}={v!r} does not fit an int16")
    return v


def battery_volts(raw: int) -> float:
    return raw / BATTERY_RAW_PER_VOLT


# --- replies -------------------------------------------------------------------------------


@dataclass(frozen=True)
class WheelPair:
    """Two int16 values: step counters (wrapping) or speeds in steps/s."""

    left: int
    right: int


@dataclass(frozen=True)
class Proximity:
    values: tuple[int, ...]  # 8 × uint16, IR0 (front right) clockwise to IR7 (front left)


@dataclass(frozen=True)
class Battery:
    raw: int

    @property
    def volts(self) -> float:
        return battery_volts(self.raw)


@dataclass(frozen=True)
class SensorBlock:
    """The all-sensors block: 103 bytes on serial, 104 over Wi-Fi (button + reserved)."""

    accel: tuple[int, int, int]
    acceleration: float
    orientation: float
    inclination: float
    gyro: tuple[int, int, int]
    magnetometer: tuple[float, float, float]
    temperature: int
    proximity: tuple[int, ...]
    ambient: tuple[int, ...]
    tof_mm: int
    microphones: tuple[int, int, int, int]
    steps: WheelPair
    battery_raw: int
    sd_state: int
    remote: tuple[int, int, int]  # TV remote: check, address, data
    selector: int
    ground_proximity: tuple[int, int, int]
    ground_ambient: tuple[int, int, int]
    button: int | None = None  # Wi-Fi only; on serial byte 102 is reserved

    # Offsets from the protocol table; one struct so encode and decode cannot drift.
    _FMT: ClassVar[str] = "<3h3f3h3fb8H8HH4H2hHB3BB3H3H"

    @property
    def battery_volts(self) -> float:
        return battery_volts(self.battery_raw)

    @classmethod
    def decode(cls, data: bytes) -> SensorBlock:
        if len(data) not in (SENSOR_BLOCK_SERIAL, SENSOR_BLOCK_WIFI):
            raise ProtocolError(
                f"sensor block of {len(data)} bytes (expected {SENSOR_BLOCK_SERIAL} or "
                f"{SENSOR_BLOCK_WIFI})"
            )
        v = struct.unpack_from(cls._FMT, data)
        return cls(
            accel=(v[0], v[1], v[2]),
            acceleration=v[3],
            orientation=v[4],
            inclination=v[5],
            gyro=(v[6], v[7], v[8]),
            magnetometer=(v[9], v[10], v[11]),
            temperature=v[12],
            proximity=tuple(v[13:21]),
            ambient=tuple(v[21:29]),
            tof_mm=v[29],
            microphones=(v[30], v[31], v[32], v[33]),
            steps=WheelPair(v[34], v[35]),
            battery_raw=v[36],
            sd_state=v[37],
            remote=(v[38], v[39], v[40]),
            selector=v[41],
            ground_proximity=(v[42], v[43], v[44]),
            ground_ambient=(v[45], v[46], v[47]),
            button=data[102] if len(data) == SENSOR_BLOCK_WIFI else None,
        )

    def encode(self, wifi: bool) -> bytes:
        body = struct.pack(
            self._FMT,
            *self.accel,
            self.acceleration,
            self.orientation,
            self.inclination,
            *self.gyro,
            *self.magnetometer,
            self.temperature,
            *self.proximity,
            *self.ambient,
            self.tof_mm,
            *self.microphones,
            self.steps.left,
            self.steps.right,
            self.battery_raw,
            self.sd_state,
            *self.remote,
            self.selector,
            *self.ground_proximity,
            *self.ground_ambient,
        )
        if wifi:
            return body + bytes([self.button or 0, 0])
        return body + b"\x00"  # "additional empty byte for future use"


# --- binary sercom commands ----------------------------------------------------------------


@dataclass(frozen=True)
class Actuators:
    """The 19-byte actuator block (binary 0xF7 and Wi-Fi packet bytes 2..20)."""

    left: int = 0  # steps/s, or a step-counter value when steps_mode
    right: int = 0
    calibrate_ir: bool = False  # one shot: the sender must clear it after sending once
    steps_mode: bool = False  # bytes 1..4 set the step counters instead of speeds
    leds: int = 0  # bit0 LED1, bit1 LED3, bit2 LED5, bit3 LED7, bit4 body, bit5 front
    rgb: tuple[int, ...] = field(default=(0,) * 12)  # LEDs 2, 4, 6, 8: r, g, b each 0..100
    sound: int = 0  # bit0..4 melodies/tones, bit5 stop
    obstacle_avoidance: bool = False  # only ever decoded: we never switch it on

    def encode(self) -> bytes:
        if self.obstacle_avoidance:
            raise ValueError("obstacle avoidance must stay off (the robot would steer itself)")
        if len(self.rgb) != 12 or not all(0 <= c <= 100 for c in self.rgb):
            raise ValueError(f"rgb must be 12 values 0..100, got {self.rgb!r}")
        if not 0 <= self.leds <= 0x3F or not 0 <= self.sound <= 0x3F:
            raise ValueError("leds and sound are 6-bit masks")
        settings = (1 if self.calibrate_ir else 0) | (4 if self.steps_mode else 0)
        return struct.pack(
            "<Bhh", settings, _check_int16("left", self.left), _check_int16("right", self.right)
        ) + bytes([self.leds, *self.rgb, self.sound])

    @classmethod
    def decode(cls, block: bytes) -> Actuators:
        if len(block) != ACTUATOR_BLOCK:
            raise ProtocolError(f"actuator block of {len(block)} bytes (expected 19)")
        settings, left, right = struct.unpack_from("<Bhh", block)
        return cls(
            left=left,
            right=right,
            calibrate_ir=bool(settings & 1),
            steps_mode=bool(settings & 4),
            obstacle_avoidance=bool(settings & 2),
            leds=block[5],
            rgb=tuple(block[6:18]),
            sound=block[18],
        )


@dataclass(frozen=True)
class SetSpeeds:
    left: int
    right: int
    reply_size: ClassVar[int] = 0

    def encode(self) -> bytes:
        return struct.pack(
            "<Bhh", SET_SPEEDS, _check_int16("left", self.left), _check_int16("right", self.right)
        )


@dataclass(frozen=True)
class SetSteps:
    left: int
    right: int
    reply_size: ClassVar[int] = 0

    def encode(self) -> bytes:
        return struct.pack(
            "<Bhh", SET_STEPS, _check_int16("left", self.left), _check_int16("right", self.right)
        )


@dataclass(frozen=True)
class SetActuators:
    block: Actuators
    reply_size: ClassVar[int] = 0

    def encode(self) -> bytes:
        return bytes([SET_ALL_ACTUATORS]) + self.block.encode()


@dataclass(frozen=True)
class GetSteps:
    reply_size: ClassVar[int] = 4

    def encode(self) -> bytes:
        return bytes([GET_STEPS])

    def decode(self, data: bytes) -> WheelPair:
        return WheelPair(*struct.unpack("<hh", data))


@dataclass(frozen=True)
class GetSpeeds:
    reply_size: ClassVar[int] = 4

    def encode(self) -> bytes:
        return bytes([GET_SPEEDS])

    def decode(self, data: bytes) -> WheelPair:
        return WheelPair(*struct.unpack("<hh", data))


@dataclass(frozen=True)
class GetProximity:
    reply_size: ClassVar[int] = 16

    def encode(self) -> bytes:
        return bytes([GET_PROXIMITY])

    def decode(self, data: bytes) -> Proximity:
        return Proximity(struct.unpack("<8H", data))


@dataclass(frozen=True)
class GetBattery:
    reply_size: ClassVar[int] = 2

    def encode(self) -> bytes:
        return bytes([GET_BATTERY])

    def decode(self, data: bytes) -> Battery:
        return Battery(struct.unpack("<H", data)[0])


@dataclass(frozen=True)
class GetAllSensors:
    reply_size: ClassVar[int] = SENSOR_BLOCK_SERIAL

    def encode(self) -> bytes:
        return bytes([GET_ALL_SENSORS])

    def decode(self, data: bytes) -> SensorBlock:
        return SensorBlock.decode(data)


Command = (
    SetSpeeds
    | SetSteps
    | SetActuators
    | GetSteps
    | GetSpeeds
    | GetProximity
    | GetBattery
    | GetAllSensors
)
Reply = WheelPair | Proximity | Battery | SensorBlock


def encode_chain(commands: Sequence[Command]) -> bytes:
    """One chain: the commands back to back, then the 0x00 terminator."""
    return b"".join(c.encode() for c in commands) + bytes([TERMINATOR])


def chain_reply_size(commands: Sequence[Command]) -> int:
    return sum(c.reply_size for c in commands)


def decode_chain_reply(commands: Sequence[Command], data: bytes) -> list[Reply]:
    """Split the unframed reply of a chain into one value per reading command."""
    want = chain_reply_size(commands)
    if len(data) != want:
        raise ProtocolError(f"chain reply of {len(data)} bytes, expected {want}")
    out: list[Reply] = []
    at = 0
    for c in commands:
        if c.reply_size:
            chunk = data[at : at + c.reply_size]
            at += c.reply_size
            out.append(c.decode(chunk))  # type: ignore[union-attr]
    return out


# --- ASCII ---------------------------------------------------------------------------------

BANNER = (
    b"\x0c\x07WELCOME to the SerCom protocol on e-Puck\r\n"
    b'the EPFL education robot type "H" for help\r\n'
)
UNKNOWN_COMMAND = b"z,Command not found\r\n"

# Sent before the ASCII handshake. If a previous program died halfway through a
# binary command, the robot is still waiting for that command's arguments (up to
# 19 for 0xF7): zeros complete it harmlessly (speed 0, LEDs off) and then act as
# chain terminators, which an idle robot ignores. The `\r` then ends any half
# ASCII line, so the `V\r` that follows is read as a command of its own.
RESYNC = bytes(ACTUATOR_BLOCK + 1) + b"\r"


def encode_ascii(letter: str, *args: int) -> bytes:
    if len(letter) != 1 or not letter.isalpha():
        raise ValueError(f"an ASCII command is one letter, got {letter!r}")
    return ",".join([letter, *map(str, args)]).encode("ascii") + b"\r"


def parse_ascii_reply(line: bytes) -> tuple[str, list[str]]:
    """`b'q,12,-4\\r\\n'` → ('q', ['12', '-4']). `z,...` (unknown command) raises."""
    text = line.strip(b"\r\n").decode("ascii", "replace")
    if not text:
        raise ProtocolError("empty ASCII reply")
    letter, *fields = text.split(",")
    if letter == "z":
        raise ProtocolError(f"the robot does not know the command ({text})")
    return letter, fields


# --- Wi-Fi ---------------------------------------------------------------------------------


def encode_wifi_packet(block: Actuators, sensors: bool = True, image: bool = False) -> bytes:
    request = (REQUEST_IMAGE if image else 0) | (REQUEST_SENSORS if sensors else 0)
    return bytes([WIFI_HEADER, request]) + block.encode()


@dataclass(frozen=True)
class WifiPacket:
    block: Actuators
    sensors: bool
    image: bool


def decode_wifi_packet(data: bytes) -> WifiPacket:
    if len(data) != WIFI_PACKET or data[0] != WIFI_HEADER:
        raise ProtocolError(f"not a Wi-Fi command packet: {bytes(data[:4]).hex(' ')}...")
    return WifiPacket(
        Actuators.decode(data[2:]),
        sensors=bool(data[1] & REQUEST_SENSORS),
        image=bool(data[1] & REQUEST_IMAGE),
    )


@dataclass(frozen=True)
class ImageReply:
    rgb565: bytes  # 160 × 120, 2 bytes a pixel


@dataclass(frozen=True)
class SensorsReply:
    block: SensorBlock


@dataclass(frozen=True)
class AckReply:
    pass


@dataclass(frozen=True)
class Garbage:
    """Bytes skipped while looking for a reply header: the stream was out of step."""

    data: bytes


WifiEvent = ImageReply | SensorsReply | AckReply | Garbage

_REPLY_BODY = {REPLY_IMAGE: IMAGE_BYTES, REPLY_SENSORS: SENSOR_BLOCK_WIFI, REPLY_ACK: 0}


class WifiReplyParser:
    """Incremental parser of the robot → PC Wi-Fi stream.

    A byte that is not a reply header is reported as Garbage and skipped, so the
    parser resynchronises on the next header byte. (A header byte inside garbage can
    fool any resync on an unframed binary stream; the driver counts Garbage events
    and gives up on a link that keeps producing them.)"""

    def __init__(self, expect_images: bool = False) -> None:
        self._buf = bytearray()
        # A driver that never asks for images treats 0x01 as garbage: otherwise one
        # stray 0x01 would make the parser wait for 38,400 bytes that never come.
        self._sizes = dict(_REPLY_BODY)
        if not expect_images:
            del self._sizes[REPLY_IMAGE]

    def feed(self, data: bytes) -> list[WifiEvent]:
        self._buf += data
        events: list[WifiEvent] = []
        junk = bytearray()
        while self._buf:
            header = self._buf[0]
            size = self._sizes.get(header)
            if size is None:
                junk.append(header)
                del self._buf[0]
                continue
            if len(self._buf) < 1 + size:
                break
            if junk:
                events.append(Garbage(bytes(junk)))
                junk.clear()
            body = bytes(self._buf[1 : 1 + size])
            del self._buf[: 1 + size]
            if header == REPLY_SENSORS:
                events.append(SensorsReply(SensorBlock.decode(body)))
            elif header == REPLY_IMAGE:
                events.append(ImageReply(body))
            else:
                events.append(AckReply())
        if junk:
            events.append(Garbage(bytes(junk)))
        return events

    def pending(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
