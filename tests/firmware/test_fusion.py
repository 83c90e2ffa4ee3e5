"""Tilt from gravity, the complementary filter, and level calibration."""

from __future__ import annotations

import math

import pytest
from tiltfw.fusion import CalibrationError, GravityFilter, LevelCalibrator, tilt_from_gravity
from tiltfw.mpu9250 import ImuSample


def gravity(tilt_deg: float, direction_deg: float) -> tuple[float, float, float]:
    # Reaction to gravity seen from a dish tilted by τ towards φ (hardware notes):
    # (−sin τ cos φ, −sin τ sin φ, cos τ).
    t, p = math.radians(tilt_deg), math.radians(direction_deg)
    return (-math.sin(t) * math.cos(p), -math.sin(t) * math.sin(p), math.cos(t))


def test_tilt_from_gravity() -> None:
    assert tilt_from_gravity((0.0, 0.0, 1.0))[0] == 0.0
    assert tilt_from_gravity(gravity(10.0, 45.0)) == pytest.approx((10.0, 45.0))
    assert tilt_from_gravity(gravity(15.0, 300.0)) == pytest.approx((15.0, 300.0))
    # Sloping down towards +x (φ = 0): the accelerometer's x reads −sin τ.
    assert tilt_from_gravity((-math.sin(math.radians(5)), 0.0, math.cos(math.radians(5)))) == (
        pytest.approx(5.0),
        pytest.approx(0.0),
    )


def test_filter_follows_a_rotation_with_the_gyro_alone() -> None:
    f = GravityFilter(time_constant_s=1e9)  # accelerometer weight ~0
    f.update(gravity(0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    # Tilting down towards +x is a rotation about +y at 10 °/s for 1 s.
    for _ in range(100):
        g = f.update((0.0, 0.0, 1.0), (0.0, 10.0, 0.0), 0.01)
    assert tilt_from_gravity(g) == pytest.approx((10.0, 0.0), abs=1e-6)


def test_filter_rejects_a_burst_of_robot_acceleration() -> None:
    f = GravityFilter(time_constant_s=0.5)
    still = gravity(8.0, 180.0)  # sloping towards −x, so +x acceleration adds tilt
    for _ in range(300):
        f.update(still, (0.0, 0.0, 0.0), 0.01)
    # 0.1 g sideways for 0.2 s reads as ~5.7° on the raw accelerometer...
    bumped = (still[0] + 0.1, still[1], still[2])
    raw_error = abs(tilt_from_gravity(bumped)[0] - 8.0)
    for _ in range(20):
        g = f.update(bumped, (0.0, 0.0, 0.0), 0.01)
    fused_error = abs(tilt_from_gravity(g)[0] - 8.0)
    assert raw_error > 4.0
    assert fused_error < raw_error / 3  # ...a third of that at most after the filter


def test_level_calibration_averages_offsets_and_gyro_bias() -> None:
    cal = LevelCalibrator()
    for i in range(50):
        wiggle = 0.001 * ((-1) ** i)
        cal.add(ImuSample((0.04 + wiggle, -0.03, 1.06), (1.2, -0.8, 0.5 + wiggle), 25.0))
    off = cal.result()
    assert off.accel_g == pytest.approx((0.04, -0.03, 0.06), abs=1e-9)
    assert off.gyro_dps == pytest.approx((1.2, -0.8, 0.5), abs=1e-9)
    corrected = off.apply(ImuSample((0.04, -0.03, 1.06), (1.2, -0.8, 0.5), 25.0))
    assert corrected.accel_g == pytest.approx((0.0, 0.0, 1.0))


def test_level_calibration_refuses_a_moving_platform() -> None:
    cal = LevelCalibrator()
    for i in range(50):
        cal.add(ImuSample((0.1 * math.sin(i), 0.0, 1.0), (0.0, 0.0, 0.0), 25.0))
    with pytest.raises(CalibrationError, match="not at rest"):
        cal.result()
    with pytest.raises(CalibrationError, match="need at least 10"):
        LevelCalibrator().result()
