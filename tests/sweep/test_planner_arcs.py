"""The planner's turning arcs, against the kinematics they are driven with: the wheel
speeds of an arc, integrated by `rig.robots.kinematics.integrate`, trace the arc the
planner checked, reach the goal (the arc through it) or face it (a tighter turn), and
the exact inside test agrees with densely sampling the integrated path."""

from __future__ import annotations

import math

import numpy as np

from rig.robots.coverage import Rect
from rig.robots.kinematics import Pose, integrate
from rig.sweep.planner import _arc_inside, _turn_to_face, arc_wheels

AXLE, SPEED = 53.0, 128.0
N = 200  # integration steps along one arc


def _bearing_error(p: Pose, gx: float, gy: float) -> float:
    b = math.atan2(-(gy - p.y_mm), gx - p.x_mm)
    return (b - p.heading_rad + math.pi) % (2 * math.pi) - math.pi


def _run(p: Pose, curvature: float, turn: float) -> list[Pose]:
    left, right = arc_wheels(curvature, SPEED, AXLE)
    assert max(abs(left), abs(right)) <= SPEED + 1e-9
    t = turn / ((right - left) / AXLE)  # the heading turns at (right - left) / axle
    assert t > 0
    out = [p]
    for _ in range(N):
        out.append(integrate(out[-1], left * t / N, right * t / N, AXLE))
    return out


def _cases(n: int) -> list[tuple[Pose, float, float]]:
    rng = np.random.default_rng(11)
    return [
        (
            Pose(rng.uniform(-100, 100), rng.uniform(-60, 60), rng.uniform(-4, 4)),
            float(rng.uniform(-150, 150)),
            float(rng.uniform(-100, 100)),
        )
        for _ in range(n)
    ]


def test_the_arc_through_the_goal_reaches_it():
    for p, gx, gy in _cases(200):
        err = _bearing_error(p, gx, gy)
        dist = math.hypot(gx - p.x_mm, gy - p.y_mm)
        end = _run(p, 2 * math.sin(err) / dist, 2 * err)[-1]
        assert math.hypot(end.x_mm - gx, end.y_mm - gy) < 1e-3 * max(1.0, dist)


def test_a_tighter_turn_comes_to_face_the_goal():
    faced = 0
    for p, gx, gy in _cases(200):
        s = 1.0 if _bearing_error(p, gx, gy) > 0 else -1.0
        for radius in (AXLE, AXLE / 2):
            turn = _turn_to_face(p, gx, gy, radius, s)
            if turn is None:  # the goal is inside the circle: it must be
                q = (p.x_mm - s * radius * math.sin(p.heading_rad),
                     p.y_mm - s * radius * math.cos(p.heading_rad))  # fmt: skip
                assert math.hypot(gx - q[0], gy - q[1]) <= radius + 1e-6
                continue
            path = _run(p, s / radius, s * turn)
            assert abs(_bearing_error(path[-1], gx, gy)) < 1e-4
            # and it faced the goal nowhere earlier on the way: the goal stays on the
            # side it turns to until the end
            assert all(s * _bearing_error(q, gx, gy) > -1e-6 for q in path[:-1])
            faced += 1
    assert faced > 200


def test_the_inside_test_is_exact():
    area = Rect(-120.0, -80.0, 120.0, 80.0)
    disagree = 0
    for p, gx, gy in _cases(400):
        err = _bearing_error(p, gx, gy)
        dist = math.hypot(gx - p.x_mm, gy - p.y_mm)
        k = 2 * math.sin(err) / dist
        path = _run(p, k, 2 * err)
        margin = min(
            min(q.x_mm - area.x0, area.x1 - q.x_mm, q.y_mm - area.y0, area.y1 - q.y_mm)
            for q in path
        )
        if abs(margin) > 0.05:  # the dense samples miss the very extreme by a hair
            disagree += (margin >= 0) != _arc_inside(p, k, 2 * err, area)
    assert disagree == 0
