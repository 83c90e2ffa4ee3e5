"""The motion programs: where the robot, the camera height and the tilt go next.

All commands are latest-wins and never block, so `update` can run once per frame
on the capture thread."""

from __future__ import annotations

import math

from rig.config import Dish, RigConfig, RobotConfig
from rig.rig import Rig
from rig.robots.coverage import WaypointFollower, coverage_path, sweep_area
from rig.robots.kinematics import BODY_RADIUS_MM, Odometry, Pose


class CoverageGrid:
    def __init__(self, x0: float, y0: float, x1: float, y1: float, cell_mm: float) -> None:
        self.x0, self.y0, self.cell = x0, y0, cell_mm
        self.nx = max(1, math.ceil((x1 - x0) / cell_mm + 1e-9))
        self.ny = max(1, math.ceil((y1 - y0) / cell_mm + 1e-9))
        self.seen: set[tuple[int, int]] = set()

    def visit(self, x: float, y: float) -> None:
        i = min(self.nx - 1, max(0, int((x - self.x0) / self.cell)))
        j = min(self.ny - 1, max(0, int((y - self.y0) / self.cell)))
        self.seen.add((i, j))

    @property
    def fraction(self) -> float:
        return len(self.seen) / (self.nx * self.ny)


class MotionProgram:
    """Coverage path for the robot, a triangle wave for the camera height and a
    continuously varying tilt (any angle 0..max, any direction)."""

    def __init__(
        self, cfg: RigConfig, dish: Dish, robot: RobotConfig, rig: Rig, axle_mm: float
    ) -> None:
        self.cfg = cfg
        self.rig = rig
        area = sweep_area(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        lane = cfg.sweep.lane_mm or min(60.0, max(15.0, dish.diameter_mm / 3))
        self.follower = WaypointFollower(coverage_path(area, lane), robot.speed_mm_s, axle_mm)
        # the robot is placed by hand at the first waypoint, facing +x
        x, y = self.follower.path[0]
        self.odometry = Odometry(Pose(x, y, 0.0), axle_mm)
        self.grid = CoverageGrid(area.x0, area.y0, area.x1, area.y1, lane)
        g = cfg.guide
        self.z_lo, self.z_hi = g.sweep_min_mm, g.sweep_max_mm
        span = self.z_hi - self.z_lo
        self.z_speed = (
            min(g.speed_mm_s, 2 * span / cfg.sweep.z_period_s) if span > 0 else g.speed_mm_s
        )
        self.z_target = self.z_hi
        self.z_started = False
        self.tilt_next_t = 0.0
        self.t0: float | None = None

    def start(self) -> None:
        if self.z_hi > self.z_lo:
            self.rig.guide.move_to(self.z_lo)
            self.rig.guide.wait_idle(timeout_s=60.0)
        if self.rig.tilt is not None:
            self.rig.tilt.level()

    def update(self, t: float, pose: Pose, z_mm: float) -> None:
        if self.t0 is None:
            self.t0 = t
        el = t - self.t0
        left, right = self.follower.command(pose)
        self.rig.robot.set_wheel_speeds(left, right)
        self.grid.visit(pose.x_mm, pose.y_mm)
        if self.z_hi > self.z_lo and (not self.z_started or abs(z_mm - self.z_target) < 0.5):
            if self.z_started:
                self.z_target = self.z_lo if self.z_target == self.z_hi else self.z_hi
            self.z_started = True
            self.rig.guide.move_to(self.z_target, self.z_speed)
        tilt = self.rig.tilt
        if tilt is not None and el >= self.tilt_next_t:
            self.tilt_next_t = el + 0.2
            period = self.cfg.sweep.tilt_period_s
            amp = self.cfg.tilt.sweep_max_deg if self.cfg.tilt else 0.0
            tau = amp * abs(math.sin(math.pi * el / period))
            phi = (360.0 * el / (2.7 * period)) % 360.0
            tilt.set_tilt(min(tau, tilt.max_tilt_deg), phi)
