"""The coverage path and its follower, on the kinematics alone (no rendering)."""

from __future__ import annotations

import math

import pytest

from rig.robots.coverage import WaypointFollower, coverage_path, reachable, sweep_area
from rig.robots.kinematics import AXLE_MM, BODY_RADIUS_MM, Pose, integrate
from rig.sweep import CoverageGrid


@pytest.mark.parametrize(
    ("kind", "speed", "lane"), [("epuck2", 60.0, 30.0), ("khepera4", 80.0, 53.0)]
)
def test_one_lap_covers_the_arena_without_touching_a_rail(kind, speed, lane):
    width, depth, guard = 500.0, 320.0, 10.0
    rails = reachable(width, depth, guard, BODY_RADIUS_MM[kind])  # body touches a rail here
    area = sweep_area(width, depth, guard, BODY_RADIUS_MM[kind])
    path = coverage_path(area, lane)
    follower = WaypointFollower(path, speed, AXLE_MM[kind])
    grid = CoverageGrid(area.x0, area.y0, area.x1, area.y1, lane)  # as the sweep measures it
    pose = Pose(*path[0], 0.0)
    dt, sub = 1 / 30, 6  # commands once a frame, physics in finer steps
    closest = math.inf
    for _ in range(30 * 900):
        left, right = follower.command(pose)
        for _ in range(sub):
            pose = integrate(pose, left * dt / sub, right * dt / sub, AXLE_MM[kind])
            closest = min(
                closest,
                pose.x_mm - rails.x0,
                rails.x1 - pose.x_mm,
                pose.y_mm - rails.y0,
                rails.y1 - pose.y_mm,
            )
        grid.visit(pose.x_mm, pose.y_mm)
        if follower.laps:
            break
    assert follower.laps == 1, "one lap of the path did not finish in 15 minutes"
    assert closest > 1.0, f"the body came within {closest:.2f} mm of a rail"
    assert grid.fraction == 1.0
    # the path reaches the corners of where the robot may go, within the clearance
    xs, ys = [p[0] for p in path], [p[1] for p in path]
    assert min(xs) - rails.x0 <= 6 and rails.x1 - max(xs) <= 6
    assert min(ys) - rails.y0 <= 6 and rails.y1 - max(ys) <= 6


def test_sweep_area_refuses_an_arena_too_small():
    with pytest.raises(ValueError, match="no room"):
        sweep_area(150, 150, 10, 70)
