"""Commanded versus measured tilt, through the whole loop: set_tilt → slew → IK →
pulses → fake servos → forward kinematics → gravity at the crooked, offset, noisy
fake IMU → register bytes → MPU9250 driver → calibration → fusion."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from tiltfw.calibration import ServoCal
from tiltfw.config import FirmwareConfig
from tiltfw.device import Device
from tiltfw.fakes import FakeMPU9250Bus, FakePlant, FakeServos, PlantParams
from tiltfw.fusion import ImuOffsets
from tiltfw.hardware import FakeOptions, open_fake
from tiltfw.mpu9250 import MPU9250
from tiltfw.protocol import Request
from tiltfw.sensing import TiltSensor


def pointing_error_deg(t1: float, p1: float, t2: float, p2: float) -> float:
    """Angle between the two dish normals (direction errors matter less at small tilt)."""

    def normal(t: float, p: float) -> tuple[float, float, float]:
        t, p = math.radians(t), math.radians(p)
        return (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))

    a, b = normal(t1, p1), normal(t2, p2)
    return math.degrees(math.acos(min(1.0, sum(x * y for x, y in zip(a, b, strict=True)))))


class Loop:
    def __init__(self, seed: int = 1) -> None:
        self.t = 50.0
        cfg = FirmwareConfig()
        hw = open_fake(cfg, FakeOptions(seed=seed), now=lambda: self.t, sleep=self.sleep)
        self.plant = hw.plant
        self.device = Device(cfg, hw.servos, hw.sensor)
        self.device.start(self.t)
        self.device.connect(1, "test")
        self.replies: list[object] = []

    def sleep(self, s: float) -> None:
        self.t += s

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / 0.02)):
            self.t += 0.02
            self.replies += self.device.tick(self.t)
            self.device.handle(1, Request(0, "ping", {}), self.t)

    def cmd(self, cmd: str, **args: float) -> object:
        return self.device.handle(1, Request(1, cmd, args), self.t)

    def measured(self) -> tuple[float, float | None]:
        s = self.cmd("get_state")
        assert isinstance(s, dict)
        return s["measured"]["tilt_deg"], s["measured"]["direction_deg"]


def test_uncalibrated_imu_is_off_by_its_offsets() -> None:
    loop = Loop()
    loop.run(1.0)
    tilt, _ = loop.measured()
    assert tilt > 1.5  # ~3° from 60 mg offsets and the crooked mount: why calibration exists


def test_commanded_vs_measured_after_level_calibration() -> None:
    loop = Loop()
    loop.cmd("calibrate_level")
    loop.run(1.5)
    assert len(loop.replies) == 1
    worst_tilt = worst_pointing = 0.0
    for tilt in (2.0, 7.5, 15.0):
        for direction in range(0, 360, 45):
            loop.cmd("set_tilt", tilt_deg=tilt, direction_deg=float(direction), rate_dps=60.0)
            loop.run(1.5)  # slew ≤ 0.5 s, then the filter settles (τ = 0.5 s)
            m_tilt, m_dir = loop.measured()
            assert m_dir is not None
            worst_tilt = max(worst_tilt, abs(m_tilt - tilt))
            worst_pointing = max(worst_pointing, pointing_error_deg(tilt, direction, m_tilt, m_dir))
    # Residual: one level reading cannot separate zero-g offset from mount tilt
    # (second-order error, ~0.1° at 15°), plus noise. See benchmarks/bench_tilt.py.
    assert worst_tilt < 0.3
    assert worst_pointing < 0.3


def test_measured_follows_the_pulses_not_the_command() -> None:
    # Mis-calibrate one servo in the *plant* (its real centre is 40 µs off, ~3.6°):
    # the command stays perfect, the measurement must show the error.
    t = [0.0]
    cfg = FirmwareConfig()
    params = replace(
        PlantParams.ideal(cfg.geometry, cfg.servos),
        servos=(ServoCal(centre_us=1540.0), ServoCal(), ServoCal()),
    )
    plant = FakePlant(params, now=lambda: t[0])
    imu = MPU9250(
        FakeMPU9250Bus(plant, now=lambda: t[0]), sleep=lambda s: t.__setitem__(0, t[0] + s)
    )
    imu.init()
    device = Device(cfg, FakeServos(plant), TiltSensor(imu, ImuOffsets(), 0.5, 0.5))
    device.start(t[0])
    device.connect(1, "test")
    for _ in range(100):
        t[0] += 0.02
        device.tick(t[0])
    state = device.handle(1, Request(1, "get_state", {}), t[0])
    assert state["commanded"]["tilt_deg"] == 0.0
    assert state["measured"]["tilt_deg"] == pytest.approx(plant.pose().tilt_deg, abs=0.02)
    assert state["measured"]["tilt_deg"] > 1.0
