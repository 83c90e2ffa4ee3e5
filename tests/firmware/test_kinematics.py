"""Inverse/forward kinematics against poses worked out by hand.

Geometry used throughout (the firmware defaults): joint radius r = 45 mm, servo
shafts at the same radius, horn L1 = 20 mm, rod L2 = 60 mm, legs at 90°, 210°,
330°, horns pointing outwards. Home height h0 makes every horn horizontal at
level: the horn tip sits L1 outside the joint, so h0 = √(L2² − L1²) = √3200
= 56.568542 mm.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tiltfw import vec
from tiltfw.calibration import ServoCal, pulses_for
from tiltfw.kinematics import (
    LEG_AZIMUTHS_DEG,
    Geometry,
    Pose,
    Unreachable,
    horn_angles,
    horn_tip,
    joint_positions,
    normalized,
    pose_from_horn_angles,
)

GEO = Geometry()


def test_home_height_makes_level_horns_horizontal() -> None:
    assert GEO.home_height_mm == pytest.approx(math.sqrt(60**2 - 20**2))  # 56.568542
    assert horn_angles(Pose(), GEO) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_heave_that_puts_every_horn_at_30_degrees() -> None:
    # Horn at 30°: its tip is (L1 cos30, L1 sin30) = (17.3205, 10) mm from the shaft
    # (radially out, up); the joint is straight above the shaft at height z with
    # 17.3205² + (z − 10)² = 60²  →  z = 10 + √3300 = 67.445626 mm.
    # Heave = z − h0 = 10 + √3300 − √3200 = 10.877084 mm.
    heave = 10.877083970456482
    assert horn_angles(Pose(0.0, 0.0, heave), GEO) == pytest.approx((30.0, 30.0, 30.0), abs=1e-9)


def test_tilt_10_towards_leg_0() -> None:
    # τ = 10°, φ = 90° (sloping down towards leg 0). Rotation axis k = (−1, 0, 0).
    # Leg 0 (a = 90°): joint (0, 45, 0) → (0, 45 cos10°, h0 − 45 sin10°)
    #   = (0, 44.316349, 48.754374); shaft (0, 45, 0); l = (0, −0.683651, 48.754374).
    #   β = 90°: f = 2·L1·l_y = −27.346045, e = 2·L1·l_z = 1950.174980,
    #   g = |l|² − (L2² − L1²) = 0.467379 + 2377.0 − 3200 = −822.543588,
    #   asin(g/√(e²+f²)) = asin(−0.421738) = −24.944°, atan2(f, e) = −0.803°
    #   → α0 = −24.140989°  (horn tip goes down by ~8.2 mm, as the joint must).
    # Legs 1, 2 (210°, 330°): joint rises by 45·sin10°·0.5 = 3.907 mm and moves
    #   0.341826 mm along y: l = (0, 0.341826, 60.475626), β = 210°:
    #   f = 2·L1·sin210°·0.341826 = −6.836511, e = 2419.025060, g = 457.418244,
    #   asin(0.189091) = 10.899°, −atan2(f, e) = +0.162° → α1 = α2 = 11.061680°.
    a = horn_angles(Pose(10.0, 90.0), GEO)
    assert a == pytest.approx(
        (-24.14098907742287, 11.061679671750445, 11.061679671750445), abs=1e-9
    )


def test_joint_heights_follow_the_hardware_notes() -> None:
    # z_i = h − r·sin τ·cos(a_i − φ), measured from the home height.
    pose = Pose(12.0, 33.0, 2.5)
    joints = joint_positions(*pose.tilt_vector(), pose.heave_mm, GEO)
    for p, a in zip(joints, LEG_AZIMUTHS_DEG, strict=True):
        expected = 2.5 - 45.0 * math.sin(math.radians(12.0)) * math.cos(math.radians(a - 33.0))
        assert p[2] - GEO.home_height_mm == pytest.approx(expected, abs=1e-9)


def _reachable(p: Pose) -> bool:
    try:
        horn_angles(p, GEO)
    except Unreachable:
        return False
    return True


# Full tilt with a few mm of heave reaches the edge of the workspace (e.g. 15° at
# 62° with −3 mm heave is out of reach): draw only poses the linkage can take.
poses = st.builds(
    Pose,
    tilt_deg=st.floats(0.0, 15.0),
    direction_deg=st.floats(0.0, 360.0, exclude_max=True),
    heave_mm=st.floats(-3.0, 3.0),
).filter(_reachable)


@settings(max_examples=200, deadline=None)
@given(poses)
def test_every_rod_has_its_length(pose: Pose) -> None:
    # Independent of the closed form: put each horn where IK says, the rod must fit.
    angles = horn_angles(pose, GEO)
    joints = joint_positions(*pose.tilt_vector(), pose.heave_mm, GEO)
    for leg in range(3):
        assert vec.norm(vec.sub(joints[leg], horn_tip(leg, angles[leg], GEO))) == pytest.approx(
            60.0
        )


@settings(max_examples=200, deadline=None)
@given(poses)
def test_forward_kinematics_inverts_inverse(pose: Pose) -> None:
    back = pose_from_horn_angles(horn_angles(pose, GEO), GEO)
    assert back.tilt_deg == pytest.approx(pose.tilt_deg, abs=1e-6)
    assert back.heave_mm == pytest.approx(pose.heave_mm, abs=1e-6)
    if pose.tilt_deg > 1e-3:
        d = (back.direction_deg - pose.direction_deg + 180.0) % 360.0 - 180.0
        assert abs(d) < 1e-3


def test_full_tilt_is_reachable_in_every_direction() -> None:
    cals = (ServoCal(), ServoCal(), ServoCal())
    for direction in range(0, 360, 5):
        pulses_for(horn_angles(Pose(15.0, float(direction)), GEO), cals)


def test_unreachable_pose_is_rejected_not_clipped() -> None:
    # Heave 30 mm puts each joint 86.57 mm straight above its shaft, beyond the
    # L1 + L2 = 80 mm that horn and rod can span: asin argument > 1 on every leg.
    with pytest.raises(Unreachable, match="asin argument"):
        horn_angles(Pose(0.0, 0.0, 30.0), GEO)
    with pytest.raises(Unreachable) as e:
        horn_angles(Pose(15.0, 90.0, -8.0), GEO)
    assert e.value.leg == 0


def test_pulses_follow_the_per_servo_calibration() -> None:
    # 11.111 µs/° around 1500 µs: +30° → 1500 + 333.33 = 1833.33 µs; a mirrored
    # servo (sign −1) gets 1166.67 µs; a servo centred at 1440 gets 1773.33 µs.
    cals = (ServoCal(), ServoCal(sign=-1), ServoCal(centre_us=1440.0))
    p = pulses_for((30.0, 30.0, 30.0), cals)
    assert p == pytest.approx((1833.3333, 1166.6667, 1773.3333), abs=1e-3)
    for cal, pulse in zip(cals, p, strict=True):
        assert cal.horn_for(pulse) == pytest.approx(30.0)


def test_pulse_outside_a_servo_window_is_unreachable() -> None:
    cals = (ServoCal(), ServoCal(max_us=1800.0), ServoCal())
    with pytest.raises(Unreachable, match="servo 1 would need 1833 µs"):
        pulses_for((30.0, 30.0, 30.0), cals)


def test_bad_calibration_is_refused() -> None:
    with pytest.raises(ValueError, match="sign"):
        ServoCal(sign=0)
    with pytest.raises(ValueError, match="window"):
        ServoCal(min_us=400.0)


def test_negative_tilt_and_direction_wrap() -> None:
    assert normalized(-5.0, 10.0) == Pose(5.0, 190.0, 0.0)
    assert normalized(5.0, -90.0) == Pose(5.0, 270.0, 0.0)
    assert normalized(5.0, 720.0) == Pose(5.0, 0.0, 0.0)
    assert Pose.from_tilt_vector(1e-3, -1e-30).direction_deg == 0.0  # a bare % 360 gives 360.0
