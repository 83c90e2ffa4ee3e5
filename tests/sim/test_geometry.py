import math

import numpy as np
import pytest

from rig.robots.kinematics import Pose, integrate
from rig.sim.geometry import Pinhole, direction, tilt_matrix, yaw_matrix


def test_tilt_slopes_down_towards_direction():
    r = tilt_matrix(15, 90)  # 90° = up in the image (-y)
    n = r @ [0, 0, 1]
    assert n == pytest.approx(
        [0, -math.sin(math.radians(15)), math.cos(math.radians(15))], abs=1e-12
    )
    # the point of the rim at the slope direction goes down
    assert (r @ direction(math.pi / 2))[2] < 0


def test_yaw_is_counter_clockwise_in_the_image():
    p = yaw_matrix(math.pi / 2) @ [1.0, 0.0, 0.0]
    assert p == pytest.approx([0.0, -1.0, 0.0], abs=1e-12)  # +x turns to image-up


def test_pinhole_projection_by_hand():
    cam = Pinhole(1280, 720, 640.0, 640.0, 639.5, 359.5)
    # 100 mm right, 50 mm down, 20 mm above the platform, camera 420 mm up: depth 400
    uv = cam.project(np.array([100.0, 50.0, 20.0]), 420.0)
    assert uv == pytest.approx([639.5 + 640 * 100 / 400, 359.5 + 640 * 50 / 400])


def test_diff_drive_arc():
    # right wheel faster: turns counter-clockwise (left); a quarter circle of radius 100
    axle = 50.0
    r = 100.0
    quarter = math.pi / 2
    left, right = (r - axle / 2) * quarter, (r + axle / 2) * quarter
    p = integrate(Pose(0, 0, 0), left, right, axle)
    assert p.heading_rad == pytest.approx(quarter)
    assert (p.x_mm, p.y_mm) == pytest.approx((100.0, -100.0))


def test_cross3_is_numpys_cross_bit_for_bit():
    from rig.sim.geometry import cross3

    rng = np.random.default_rng(3)
    vs = [*rng.normal(size=(200, 3)), np.zeros(3), np.array([0.0, -0.0, 1.0]), np.eye(3)[1]]
    for a in vs:
        for b in vs[::7]:
            assert cross3(a, b).tobytes() == np.cross(a, b).tobytes()
