"""The motion programs: where the robot, the camera height and the tilt go next.

All commands are latest-wins and never block, so `update` can run once per frame
on the capture thread."""

from __future__ import annotations

import math
from collections.abc import Callable

from rig.config import Dish, RigConfig, RobotConfig
from rig.coverage import CoverageSpec, PoseSample, SweepEstimate, spec_from_config
from rig.devices import TiltState
from rig.rig import Rig
from rig.robots.coverage import WaypointFollower, coverage_path, sweep_area
from rig.robots.kinematics import BODY_RADIUS_MM, Odometry, Pose
from rig.sweep.planner import CoveragePlanner, Limits, drive


class LinkOdometry(Odometry):
    """The sweep's odometry. A robot reconnected on a new link counts its wheels from
    zero (rig.sweep.outage rebases this odometry then); whoever else integrates the
    same counters (the pose filter, rig.sweep.tracking) registers in `on_rebase`
    to rebase with it, or it would take that jump for motion."""

    def __init__(self, start: Pose, axle_mm: float) -> None:
        super().__init__(start, axle_mm)
        self.on_rebase: list[Callable[[], None]] = []

    def rebase(self) -> None:
        super().rebase()
        for f in self.on_rebase:
            f()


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
    """Where the robot, the camera height and the tilt go next, by `[sweep] planner`:

    * ``"boustrophedon"`` (open loop): a coverage path for the robot, a triangle wave
      for the camera height and a continuously varying tilt (any angle 0..max, any
      direction);
    * ``"coverage"`` (closed loop): toward the emptiest reachable bins of dataset
      coverage, as the sweep's own estimate counts them (rig.sweep.planner); the tilt
      direction keeps turning so that pairs stay unique while the robot stands.

    Both keep the sweep's estimate of the coverage figures (`estimate`)."""

    def __init__(
        self,
        cfg: RigConfig,
        dish: Dish,
        robot: RobotConfig,
        rig: Rig,
        axle_mm: float,
        spec: CoverageSpec | None = None,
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
        self.odometry = LinkOdometry(Pose(x, y, 0.0), axle_mm)
        self.grid = CoverageGrid(area.x0, area.y0, area.x1, area.y1, lane)
        self.spec = spec or spec_from_config(cfg, dish, robot.kind, rig.tilt is not None)
        ring_mm = dish.diameter_mm / 2 if dish.keypoints == "nine" else 0.0
        self.estimate = SweepEstimate(self.spec, ring_mm)
        self.closed_loop = cfg.sweep.planner == "coverage"
        self.planner: CoveragePlanner | None = None
        if self.closed_loop:
            tilt = rig.tilt
            t_max = 0.0
            if tilt is not None and cfg.tilt is not None:
                t_max = min(cfg.tilt.sweep_max_deg, tilt.max_tilt_deg)
            limits = Limits(
                area,
                robot.speed_mm_s,
                cfg.guide.sweep_min_mm,
                cfg.guide.sweep_max_mm,
                cfg.guide.speed_mm_s,
                cfg.guide.height_at_zero_mm,
                t_max,
                cfg.tilt.rate_dps if cfg.tilt is not None else 30.0,
                robot.speed_mm_s / axle_mm,  # the follower turns with ±speed/2 per wheel
            )
            self.planner = CoveragePlanner(self.spec, self.estimate, limits)
            self.goal_follower = WaypointFollower([(x, y)], robot.speed_mm_s, axle_mm, 2.0)
            self.tilt_phi = 0.0
            self.tilt_t: float | None = None
            self.guide_goal: float | None = None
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

    def observe(self, label: str, pose: Pose, z_mm: float, tilt: TiltState | None) -> bool:
        """Count one frame into the sweep's coverage estimate (True: it completed a
        unique pair)."""
        tau, phi = 0.0, 0.0
        if tilt is not None:
            mt, md = tilt.measured_tilt_deg, tilt.measured_direction_deg
            tau = tilt.commanded_tilt_deg if mt is None else mt
            phi = tilt.commanded_direction_deg if md is None else md
        h = self.cfg.guide.height_at_zero_mm + z_mm
        return self.estimate.frame(
            label, PoseSample(pose.x_mm, pose.y_mm, pose.heading_rad, h, tau, phi)
        )

    def update(self, t: float, pose: Pose, z_mm: float) -> None:
        if self.t0 is None:
            self.t0 = t
        if self.planner is not None:
            self._update_closed(t, pose, z_mm)
            return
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

    def _update_closed(self, t: float, pose: Pose, z_mm: float) -> None:
        assert self.planner is not None
        self.grid.visit(pose.x_mm, pose.y_mm)
        h_now = self.cfg.guide.height_at_zero_mm + z_mm
        tilt = self.rig.tilt
        tau_now = 0.0
        if tilt is not None:
            ts = tilt.state()
            mt = ts.measured_tilt_deg
            tau_now = ts.commanded_tilt_deg if mt is None else mt
        goal = self.planner.goal(t, pose, h_now, tau_now)
        if goal is None:  # every bin is full: keep the rig still
            self.rig.robot.set_wheel_speeds(0.0, 0.0)
            return
        left, right = drive(self.goal_follower, pose, goal.x_mm, goal.y_mm, self.planner.lim.area)
        self.rig.robot.set_wheel_speeds(left, right)
        if self.guide_goal is None or abs(goal.guide_mm - self.guide_goal) > 0.5:
            self.guide_goal = goal.guide_mm
            self.rig.guide.move_to(goal.guide_mm, self.cfg.guide.speed_mm_s)
        if tilt is not None and (self.tilt_t is None or t - self.tilt_t >= 0.2):
            # the direction turns at about the platform's rate, so the tilt vector moves
            # by more than dedup's threshold between pairs even while the robot stands
            dt = 0.0 if self.tilt_t is None else t - self.tilt_t
            self.tilt_t = t
            rate = self.planner.lim.tilt_rate_dps
            if goal.tilt_deg > 0.5:
                step = math.degrees(0.8 * rate * dt / goal.tilt_deg)
                self.tilt_phi = (self.tilt_phi + step) % 360
            tilt.set_tilt(min(goal.tilt_deg, tilt.max_tilt_deg), self.tilt_phi)
