"""MPU9250 accelerometer + gyro over I²C (register map RM-MPU-9250A-00).

Only the accelerometer and gyro are used (tilt needs gravity and rotation rate,
not the magnetometer), so MPU6500/MPU9255 clones work too: they are accepted
with a warning rather than refused, because that is what cheap boards carry.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Callable, Protocol

from tiltfw.vec import Vec3

ADDRESS = 0x68  # 0x69 with AD0 high

SMPLRT_DIV = 0x19
CONFIG = 0x1A
GYRO_CONFIG = 0x1B
ACCEL_CONFIG = 0x1C
ACCEL_CONFIG2 = 0x1D
ACCEL_XOUT_H = 0x3B
PWR_MGMT_1 = 0x6B
WHO_AM_I = 0x75

WHO_AM_I_MPU9250 = 0x71
CLONES = {0x73: "MPU9255", 0x70: "MPU6500"}

ACCEL_LSB_PER_G = 16384.0  # ±2 g full scale
GYRO_LSB_PER_DPS = 131.0  # ±250 °/s full scale
TEMP_LSB_PER_C = 333.87
TEMP_OFFSET_C = 21.0

# (register, value, pause after the write in seconds), in datasheet order.
INIT_SEQUENCE: tuple[tuple[int, int, float], ...] = (
    (PWR_MGMT_1, 0x80, 0.1),  # device reset; registers need 100 ms to come back
    (PWR_MGMT_1, 0x01, 0.0),  # wake, clock from the gyro PLL (steadier than the RC oscillator)
    (CONFIG, 0x03, 0.0),  # gyro DLPF 41 Hz
    (ACCEL_CONFIG2, 0x03, 0.0),  # accel DLPF 41 Hz
    (SMPLRT_DIV, 9, 0.0),  # 1 kHz / (1 + 9) = 100 Hz
    (GYRO_CONFIG, 0x00, 0.0),  # ±250 °/s
    (ACCEL_CONFIG, 0x00, 0.0),  # ±2 g
)

log = logging.getLogger(__name__)


class I2CBus(Protocol):
    """The subset of smbus2.SMBus used here, so a fake bus can stand in."""

    def read_byte_data(self, i2c_addr: int, register: int) -> int: ...

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None: ...

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> Sequence[int]: ...


class ImuError(RuntimeError):
    """The IMU is missing, is not an MPU9250-compatible part, or stopped answering."""


@dataclass(frozen=True)
class ImuSample:
    accel_g: Vec3
    gyro_dps: Vec3
    temp_c: float


@dataclass(frozen=True)
class Identity:
    who_am_i: int
    part: str
    warning: str | None


def identify(who_am_i: int, address: int = ADDRESS) -> Identity:
    if who_am_i == WHO_AM_I_MPU9250:
        return Identity(who_am_i, "MPU9250", None)
    if who_am_i in CLONES:
        part = CLONES[who_am_i]
        return Identity(
            who_am_i,
            part,
            f"IMU at 0x{address:02x} reports WHO_AM_I 0x{who_am_i:02x} ({part}), not 0x71 "
            f"(MPU9250): probably a clone board. Its accelerometer and gyro registers match "
            f"and are used as usual; only the magnetometer differs, and it is not used.",
        )
    raise ImuError(
        f"IMU at 0x{address:02x} reports WHO_AM_I 0x{who_am_i:02x}; expected 0x71 (MPU9250) "
        f"or a clone (0x73 MPU9255, 0x70 MPU6500). Check the wiring, the I²C address "
        f"(0x68, or 0x69 with AD0 high) and that nothing else sits at that address."
    )


def decode_sample(data: Sequence[int]) -> ImuSample:
    """14 bytes from ACCEL_XOUT_H: accel x y z, temperature, gyro x y z, big-endian int16."""
    if len(data) != 14:
        raise ImuError(f"expected 14 bytes from 0x3B, got {len(data)}")
    ax, ay, az, temp, gx, gy, gz = struct.unpack(">7h", bytes(data))
    return ImuSample(
        accel_g=(ax / ACCEL_LSB_PER_G, ay / ACCEL_LSB_PER_G, az / ACCEL_LSB_PER_G),
        gyro_dps=(gx / GYRO_LSB_PER_DPS, gy / GYRO_LSB_PER_DPS, gz / GYRO_LSB_PER_DPS),
        temp_c=temp / TEMP_LSB_PER_C + TEMP_OFFSET_C,
    )


class MPU9250:
    def __init__(
        self,
        bus: I2CBus,
        address: int = ADDRESS,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._bus = bus
        self._address = address
        self._sleep = sleep
        self.identity: Identity | None = None

    def init(self) -> Identity:
        """Check the part, then configure it; raises ImuError with a readable cause."""
        try:
            who = self._bus.read_byte_data(self._address, WHO_AM_I)
        except OSError as e:
            raise ImuError(
                f"no IMU answers at I²C address 0x{self._address:02x} ({e}); check wiring and "
                f"that I²C is enabled (raspi-config → Interface Options → I2C)"
            ) from e
        ident = identify(who, self._address)
        if ident.warning:
            log.warning(ident.warning)
        try:
            for register, value, pause in INIT_SEQUENCE:
                self._bus.write_byte_data(self._address, register, value)
                if pause:
                    self._sleep(pause)
        except OSError as e:
            raise ImuError(
                f"IMU at 0x{self._address:02x} stopped answering during init: {e}"
            ) from e
        self.identity = ident
        return ident

    def read(self) -> ImuSample:
        try:
            data = self._bus.read_i2c_block_data(self._address, ACCEL_XOUT_H, 14)
        except OSError as e:
            raise ImuError(f"IMU read failed at 0x{self._address:02x}: {e}") from e
        return decode_sample(data)
