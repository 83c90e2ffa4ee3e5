"""Fake hardware that closes the loop: servo output → linkage → IMU.

The fake servos move their horns towards the angle the *pulses* ask for (at
the RDS3115MG's ~375 °/s, using the plant's own calibration, which need not be
the firmware's); the dish pose is the forward kinematics of the horn angles;
the fake MPU9250 reads the gravity and rotation that pose implies, through a
slightly crooked mount, with zero-g offsets, gyro bias and noise, encoded in
its real register layout. So a firmware bug anywhere between "set_tilt" and
"pulses" shows up as a measured tilt that disagrees with the command.
"""

from __future__ import annotations

import math
import random
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Callable

from tiltfw import mpu9250 as reg
from tiltfw import vec
from tiltfw.calibration import ABSOLUTE_MAX_US, ABSOLUTE_MIN_US, ServoCal
from tiltfw.kinematics import Geometry, Pose, dish_rotation, pose_from_horn_angles
from tiltfw.mpu9250 import ImuSample
from tiltfw.vec import Vec3


@dataclass(frozen=True)
class PlantParams:
    geometry: Geometry = field(default_factory=Geometry)
    servos: tuple[ServoCal, ServoCal, ServoCal] = (ServoCal(), ServoCal(), ServoCal())
    servo_speed_dps: float = 375.0  # 60° in 0.16 s
    # Board glued on slightly crooked: this much tilt towards this azimuth.
    mount_tilt_deg: float = 0.8
    mount_direction_deg: float = 30.0
    accel_bias_g: Vec3 = (0.045, -0.030, 0.060)  # the part's zero-g offsets (±60-80 mg)
    accel_noise_g: float = 0.002  # ~300 µg/√Hz over the 41 Hz filter
    gyro_bias_dps: Vec3 = (1.2, -0.8, 0.5)
    gyro_noise_dps: float = 0.05
    # The robot's own acceleration (world frame, g): the thing fusion must reject.
    external_accel_g: Callable[[float], Vec3] = field(default=lambda t: (0.0, 0.0, 0.0))
    seed: int = 1

    @staticmethod
    def ideal(geometry: Geometry, servos: Sequence[ServoCal]) -> PlantParams:
        """A perfect IMU on a perfect mount: for tests of the kinematics alone."""
        return PlantParams(
            geometry=geometry,
            servos=(servos[0], servos[1], servos[2]),
            mount_tilt_deg=0.0,
            accel_bias_g=(0.0, 0.0, 0.0),
            accel_noise_g=0.0,
            gyro_bias_dps=(0.0, 0.0, 0.0),
            gyro_noise_dps=0.0,
        )


class FakePlant:
    """The physical platform: servos, linkage, dish and the IMU chip glued to it."""

    def __init__(self, params: PlantParams, now: Callable[[], float] = time.monotonic) -> None:
        self.params = params
        self._now = now
        self._t = now()
        self._horns = [0.0, 0.0, 0.0]  # true horn angles, degrees
        self._targets: list[float] | None = None  # None: relaxed, horns stay put
        self._pose = Pose()
        mt, md = math.radians(params.mount_tilt_deg), math.radians(params.mount_direction_deg)
        self._mount = dish_rotation(mt * math.cos(md), mt * math.sin(md))
        self._rng = random.Random(params.seed)
        self._last_imu: tuple[float, vec.Mat3] | None = None
        self.pulses: tuple[float, ...] | None = None
        # told (t, pose) whenever the horns move the dish: how an emulated rig's camera
        # learns the platform's true pose (`--fake-report-pose`)
        self.on_pose: Callable[[float, Pose], None] | None = None

    # --- servo side -----------------------------------------------------------------

    def command(self, pulses_us: Sequence[float] | None) -> None:
        self.advance()
        if pulses_us is None:
            self.pulses = None
            self._targets = None
            return
        self.pulses = tuple(pulses_us)
        targets = []
        for i, (p, cal) in enumerate(zip(pulses_us, self.params.servos)):
            # A real servo ignores pulses outside its range and holds position.
            in_range = ABSOLUTE_MIN_US <= p <= ABSOLUTE_MAX_US
            targets.append(cal.horn_for(p) if in_range else self._horns[i])
        self._targets = targets

    def advance(self) -> None:
        t = self._now()
        dt = t - self._t
        if dt <= 0:
            return
        self._t = t
        if self._targets is None:
            return
        step = self.params.servo_speed_dps * dt
        moved = False
        for i, target in enumerate(self._targets):
            d = target - self._horns[i]
            if d:
                self._horns[i] += max(-step, min(step, d))
                moved = True
        if moved:
            self._pose = pose_from_horn_angles(self._horns, self.params.geometry, self._pose)
            if self.on_pose is not None:
                self.on_pose(t, self._pose)

    def pose(self) -> Pose:
        self.advance()
        return self._pose

    def horn_angles(self) -> tuple[float, float, float]:
        self.advance()
        return (self._horns[0], self._horns[1], self._horns[2])

    # --- IMU side ------------------------------------------------------------------------

    def sensor_rotation(self) -> vec.Mat3:
        tx, ty = self.pose().tilt_vector()
        return vec.mat_mul(dish_rotation(tx, ty), self._mount)

    def imu_sample(self) -> ImuSample:
        p = self.params
        r_sensor = self.sensor_rotation()
        world_to_sensor = vec.transpose(r_sensor)
        t = self._t
        # Specific force: reaction to gravity (+z, 1 g) plus the robot's acceleration.
        f_world = vec.add((0.0, 0.0, 1.0), p.external_accel_g(t))
        accel = vec.add(vec.mat_vec(world_to_sensor, f_world), p.accel_bias_g)
        accel = vec.add(accel, self._noise(p.accel_noise_g))
        # Body rate: the rotation between this sample and the previous one.
        gyro: Vec3 = (0.0, 0.0, 0.0)
        if self._last_imu is not None and t > self._last_imu[0]:
            delta = vec.mat_mul(vec.transpose(self._last_imu[1]), r_sensor)
            gyro = vec.scale(
                vec.rotation_vector(delta), math.degrees(1.0) / (t - self._last_imu[0])
            )
        self._last_imu = (t, r_sensor)
        gyro = vec.add(vec.add(gyro, p.gyro_bias_dps), self._noise(p.gyro_noise_dps))
        return ImuSample(accel, gyro, 25.0)

    def _noise(self, sigma: float) -> Vec3:
        g = self._rng.gauss
        return (g(0.0, sigma), g(0.0, sigma), g(0.0, sigma))


class FakeServos:
    """ServoOutput that drives a FakePlant."""

    name = "fake"

    def __init__(self, plant: FakePlant) -> None:
        self.plant = plant

    def set_pulses(self, pulses_us: Sequence[float]) -> None:
        self.plant.command(pulses_us)

    def relax(self) -> None:
        self.plant.command(None)

    def close(self) -> None:
        pass


def _int16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


class FakeMPU9250Bus:
    """An I²C bus with one MPU9250 on it, register-accurate for what the driver uses:
    WHO_AM_I, reset (the chip does not answer for 100 ms afterwards), the full-scale
    bits, and the 14 data bytes at 0x3B computed from the plant's physics."""

    RESET_BUSY_S = 0.1

    def __init__(
        self,
        plant: FakePlant | None,
        address: int = reg.ADDRESS,
        who_am_i: int = reg.WHO_AM_I_MPU9250,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.plant = plant
        self.address = address
        self._now = now
        self._regs: dict[int, int] = {}
        self._who_am_i = who_am_i
        self._busy_until = -math.inf
        self.writes: list[tuple[int, int]] = []
        self._power_on()

    def _power_on(self) -> None:
        self._regs = {reg.WHO_AM_I: self._who_am_i, reg.PWR_MGMT_1: 0x01}

    def _check(self, i2c_addr: int) -> None:
        if i2c_addr != self.address:
            raise OSError(121, "Remote I/O error")  # what smbus2 raises on a NACK
        if self._now() < self._busy_until:
            raise OSError(121, "Remote I/O error (device still resetting)")

    def read_byte_data(self, i2c_addr: int, register: int) -> int:
        self._check(i2c_addr)
        return self._regs.get(register, 0)

    def write_byte_data(self, i2c_addr: int, register: int, value: int) -> None:
        self._check(i2c_addr)
        self.writes.append((register, value))
        if register == reg.PWR_MGMT_1 and value & 0x80:
            self._power_on()
            self._busy_until = self._now() + self.RESET_BUSY_S
            return
        self._regs[register] = value & 0xFF

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int) -> list[int]:
        self._check(i2c_addr)
        if register == reg.ACCEL_XOUT_H and length == 14:
            return list(self.encode(self._sample()))
        return [self._regs.get(register + i, 0) for i in range(length)]

    def _sample(self) -> ImuSample:
        if self.plant is None:
            return ImuSample((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 25.0)
        return self.plant.imu_sample()

    def encode(self, s: ImuSample) -> bytes:
        """The chip's side of decode_sample, honouring the configured full scales."""
        accel_fs = (self._regs.get(reg.ACCEL_CONFIG, 0) >> 3) & 0x3
        gyro_fs = (self._regs.get(reg.GYRO_CONFIG, 0) >> 3) & 0x3
        a_lsb = reg.ACCEL_LSB_PER_G / (1 << accel_fs)
        g_lsb = reg.GYRO_LSB_PER_DPS / (1 << gyro_fs)
        raw = [_int16(a * a_lsb) for a in s.accel_g]
        raw.append(_int16((s.temp_c - reg.TEMP_OFFSET_C) * reg.TEMP_LSB_PER_C))
        raw += [_int16(g * g_lsb) for g in s.gyro_dps]
        return struct.pack(">7h", *raw)
