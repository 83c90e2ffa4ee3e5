"""Measured tilt from the IMU: level calibration and gyro + accelerometer fusion.

A static accelerometer on the dish reads the reaction to gravity, which in the
dish frame is (−sin τ cos φ, −sin τ sin φ, cos τ) g; hence
τ = atan2(√(ax² + ay²), az) and φ = atan2(−ay, −ax). The robot's own
acceleration corrupts it (0.1 g ≈ 5.7°), so the gravity vector is propagated
with the gyro and only pulled slowly towards the accelerometer (complementary
filter with a time constant of ~0.5 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltfw import vec
from tiltfw.mpu9250 import ImuSample
from tiltfw.vec import Vec3


def tilt_from_gravity(v: Vec3) -> tuple[float, float]:
    """Gravity reaction in the sensor frame → (tilt°, direction°)."""
    tilt = math.degrees(math.atan2(math.hypot(v[0], v[1]), v[2]))
    direction = math.degrees(math.atan2(-v[1], -v[0])) % 360.0
    return tilt, (0.0 if direction >= 360.0 else direction)


@dataclass(frozen=True)
class ImuOffsets:
    """Subtracted from every reading. The accelerometer offset also absorbs the
    small tilt of the sensor on its mount, which is what "calibrate level" means."""

    accel_g: Vec3 = (0.0, 0.0, 0.0)
    gyro_dps: Vec3 = (0.0, 0.0, 0.0)

    def apply(self, s: ImuSample) -> ImuSample:
        return ImuSample(
            vec.sub(s.accel_g, self.accel_g), vec.sub(s.gyro_dps, self.gyro_dps), s.temp_c
        )


class GravityFilter:
    def __init__(self, time_constant_s: float = 0.5, accel_gate_g: float = 0.15) -> None:
        self.time_constant_s = time_constant_s
        # Readings this far from 1 g are mostly the robot accelerating: trust the gyro.
        self.accel_gate_g = accel_gate_g
        self.gravity: Vec3 | None = None

    def reset(self) -> None:
        self.gravity = None

    def update(self, accel_g: Vec3, gyro_dps: Vec3, dt: float) -> Vec3:
        if self.gravity is None or dt <= 0:
            self.gravity = accel_g
            return accel_g
        # A vector fixed in the world, seen from a sensor turning at ω, turns by −ω·dt.
        w = vec.scale(gyro_dps, -math.radians(1.0) * dt)
        predicted = vec.mat_vec(vec.rotation_from_vector(w), self.gravity)
        if abs(vec.norm(accel_g) - 1.0) > self.accel_gate_g:
            self.gravity = predicted
        else:
            k = self.time_constant_s / (self.time_constant_s + dt)
            self.gravity = vec.add(vec.scale(predicted, k), vec.scale(accel_g, 1.0 - k))
        return self.gravity


class CalibrationError(RuntimeError):
    pass


class LevelCalibrator:
    """Averages readings taken while the platform is level and at rest."""

    def __init__(self, max_accel_std_g: float = 0.02, max_gyro_std_dps: float = 1.0) -> None:
        self.max_accel_std_g = max_accel_std_g
        self.max_gyro_std_dps = max_gyro_std_dps
        self._samples: list[ImuSample] = []

    def add(self, raw: ImuSample) -> None:
        self._samples.append(raw)

    def __len__(self) -> int:
        return len(self._samples)

    def result(self) -> ImuOffsets:
        n = len(self._samples)
        if n < 10:
            raise CalibrationError(f"only {n} IMU samples while level; need at least 10")
        acc_mean, acc_std = _mean_std([s.accel_g for s in self._samples])
        gyr_mean, gyr_std = _mean_std([s.gyro_dps for s in self._samples])
        if max(acc_std) > self.max_accel_std_g or max(gyr_std) > self.max_gyro_std_dps:
            raise CalibrationError(
                f"platform not at rest during calibration (accel std {max(acc_std):.3f} g, "
                f"gyro std {max(gyr_std):.2f} °/s): stop the robot and try again"
            )
        # At level the reading should be (0, 0, 1) g.
        return ImuOffsets(accel_g=vec.sub(acc_mean, (0.0, 0.0, 1.0)), gyro_dps=gyr_mean)


def _mean_std(rows: list[Vec3]) -> tuple[Vec3, Vec3]:
    n = len(rows)
    mean = tuple(sum(r[i] for r in rows) / n for i in range(3))
    std = tuple(math.sqrt(sum((r[i] - mean[i]) ** 2 for r in rows) / n) for i in range(3))
    return (mean[0], mean[1], mean[2]), (std[0], std[1], std[2])
