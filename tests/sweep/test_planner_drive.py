"""The coverage planner's drive: it keeps the dish moving, and never leaves the sweep
area, whatever the pose and the goal inside it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.robots.coverage import WaypointFollower, sweep_area
from rig.robots.kinematics import AXLE_MM, BODY_RADIUS_MM, Pose, integrate
from rig.sweep.planner import drive

FPS = 30.0


@pytest.mark.parametrize("kind, speed", [("epuck2", 60.0), ("epuck2", 128.0), ("khepera4", 80.0)])
def test_random_goals_never_take_the_robot_out_of_the_sweep_area(kind, speed):
    """A property over random poses and goals in the arena of examples/sim.toml: the
    robot centre, integrated exactly from the commanded wheel speeds, stays in the
    area (straight legs run between points of a convex area; pivot turns only where
    their arc is checked to stay in it)."""
    area = sweep_area(500, 320, 10, BODY_RADIUS_MM[kind])
    axle = AXLE_MM[kind]
    rng = np.random.default_rng(7)
    worst = 0.0
    moving = frames = 0
    for _ in range(60):
        pose = Pose(
            rng.uniform(area.x0, area.x1), rng.uniform(area.y0, area.y1), rng.uniform(-3.2, 3.2)
        )
        f = WaypointFollower([(0.0, 0.0)], speed, axle, 2.0)
        for _ in range(8):  # a chain of goals, as the planner sends them
            gx, gy = rng.uniform(area.x0, area.x1), rng.uniform(area.y0, area.y1)
            for _ in range(int(20 * FPS)):
                left, right = drive(f, pose, gx, gy, area)
                assert max(abs(left), abs(right)) <= speed + 1e-9
                pose = integrate(pose, left / FPS, right / FPS, axle)
                out = max(area.x0 - pose.x_mm, pose.x_mm - area.x1)
                out = max(out, area.y0 - pose.y_mm, pose.y_mm - area.y1)
                worst = max(worst, out)
                frames += 1
                moving += (left + right) / 2 > 0.2 * speed
                if math.hypot(gx - pose.x_mm, gy - pose.y_mm) < 15.0:
                    break  # arrived: the planner sends the next goal
    assert worst < 0.5, worst  # the pivot's arc is checked at 15° steps: its sagitta
    assert moving / frames > 0.6  # mostly driving forward, not turning on the spot


def test_it_closes_on_an_edge_of_the_sweep_area_no_faster_than_on_a_goal():
    """Wherever it is and however it heads, the dish's speed toward each edge of the
    sweep area is at most 2/s x the distance left + 5 mm/s, as toward a goal."""
    area = sweep_area(500, 320, 10, BODY_RADIUS_MM["epuck2"])
    rng = np.random.default_rng(3)
    f = WaypointFollower([(0.0, 0.0)], 128.0, AXLE_MM["epuck2"], 2.0)
    for _ in range(3000):
        pose = Pose(
            rng.uniform(area.x0, area.x1), rng.uniform(area.y0, area.y1), rng.uniform(-3.2, 3.2)
        )
        gx, gy = rng.uniform(area.x0, area.x1), rng.uniform(area.y0, area.y1)
        left, right = drive(f, pose, gx, gy, area)
        v = (left + right) / 2
        vx, vy = v * math.cos(pose.heading_rad), -v * math.sin(pose.heading_rad)
        for closing, dist in (
            (vx, area.x1 - pose.x_mm),
            (-vx, pose.x_mm - area.x0),
            (vy, area.y1 - pose.y_mm),
            (-vy, pose.y_mm - area.y0),
        ):
            assert closing <= 2.0 * dist + 5.0 + 1e-9


def test_a_pose_put_outside_the_sweep_area_drives_back_in():
    """The camera fix may put the pose a little past the area's edge: the robot does
    not spin on the spot there for ever, it comes back in."""
    kind = "epuck2"
    area = sweep_area(500, 320, 10, BODY_RADIUS_MM[kind])
    axle = AXLE_MM[kind]
    f = WaypointFollower([(0.0, 0.0)], 128.0, axle, 2.0)
    for heading in np.linspace(-3.1, 3.1, 12):
        pose = Pose(0.0, area.y1 + 1.5, float(heading))
        gx, gy = 100.0, area.y1 - 20.0
        for _ in range(int(10 * FPS)):
            left, right = drive(f, pose, gx, gy, area)
            pose = integrate(pose, left / FPS, right / FPS, axle)
            assert pose.y_mm <= area.y1 + 1.5 + 0.5
            if math.hypot(gx - pose.x_mm, gy - pose.y_mm) < 15.0:
                break
        assert math.hypot(gx - pose.x_mm, gy - pose.y_mm) < 15.0, heading
