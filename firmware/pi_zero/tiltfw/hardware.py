"""Wire up the servo output and the IMU: the real ones, or the closed-loop fakes."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from typing import Callable

from tiltfw import mpu9250
from tiltfw.config import FirmwareConfig
from tiltfw.fakes import FakeMPU9250Bus, FakePlant, FakeServos, PlantParams
from tiltfw.fusion import ImuOffsets
from tiltfw.mpu9250 import MPU9250, ImuError
from tiltfw.persist import load_offsets
from tiltfw.sensing import TiltSensor
from tiltfw.servos import PCA9685Servos, PigpioServos, ServoOutput, open_smbus

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FakeOptions:
    seed: int = 1
    who_am_i: int = mpu9250.WHO_AM_I_MPU9250
    ideal: bool = False  # no IMU offsets or noise
    servo_speed_dps: float | None = None


@dataclass
class Hardware:
    servos: ServoOutput
    sensor: TiltSensor
    plant: FakePlant | None = None  # only with fake hardware


def _sensor(cfg: FirmwareConfig, imu: MPU9250 | None, error: str | None) -> TiltSensor:
    offsets = ImuOffsets()
    try:
        offsets = load_offsets(cfg.imu.calibration_file) or offsets
    except (OSError, ValueError) as e:
        log.error("ignoring the IMU calibration file: %s", e)
    return TiltSensor(imu, offsets, cfg.imu.time_constant_s, cfg.imu.direction_min_tilt_deg, error)


def _init_imu(imu: MPU9250) -> str | None:
    try:
        imu.init()
    except ImuError as e:
        log.error("%s; running without a measured tilt", e)
        return str(e)
    return None


def open_real(cfg: FirmwareConfig) -> Hardware:
    out = cfg.output
    servos: ServoOutput
    if out.backend == "pigpio":
        servos = PigpioServos(out.gpios, out.pigpio_host, out.pigpio_port)
    elif out.backend == "pca9685":
        servos = PCA9685Servos(
            open_smbus(out.pca9685_bus), out.pca9685_channels, out.pca9685_address
        )
    else:
        raise ValueError("output.backend 'fake' needs --fake-hardware")
    imu: MPU9250 | None = None
    error: str | None = "disabled in the config (imu.enabled = false)"
    if cfg.imu.enabled:
        imu = MPU9250(open_smbus(cfg.imu.bus), cfg.imu.address)
        error = _init_imu(imu)
        if error:
            imu = None
    return Hardware(servos, _sensor(cfg, imu, error))


def open_fake(
    cfg: FirmwareConfig,
    options: FakeOptions,
    now: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> Hardware:
    """The real driver code against a simulated platform: FakeServos move a FakePlant,
    and the unmodified MPU9250 driver reads it through FakeMPU9250Bus. `now` and
    `sleep` must agree (tests pass a manual clock whose sleep advances it)."""
    params = (
        PlantParams.ideal(cfg.geometry, cfg.servos)
        if options.ideal
        else PlantParams(geometry=cfg.geometry, servos=cfg.servos, seed=options.seed)
    )
    if options.servo_speed_dps is not None:
        params = replace(params, servo_speed_dps=options.servo_speed_dps)
    plant = FakePlant(params, now)
    bus = FakeMPU9250Bus(plant, cfg.imu.address, options.who_am_i, now)
    imu = MPU9250(bus, cfg.imu.address, sleep)
    error = _init_imu(imu)
    return Hardware(FakeServos(plant), _sensor(cfg, None if error else imu, error), plant)
