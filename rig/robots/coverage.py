"""Coverage paths over the arena and a waypoint follower for differential drive."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.robots.kinematics import Pose


@dataclass(frozen=True)
class Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    def contains(self, x: float, y: float, tol: float = 1e-6) -> bool:
        return self.x0 - tol <= x <= self.x1 + tol and self.y0 - tol <= y <= self.y1 + tol


def reachable(width_mm: float, depth_mm: float, guard_mm: float, body_radius_mm: float) -> Rect:
    """Where the robot centre may go: inside the guard rails by the body radius."""
    mx = width_mm / 2 - guard_mm - body_radius_mm
    my = depth_mm / 2 - guard_mm - body_radius_mm
    if mx <= 0 or my <= 0:
        raise ValueError(
            f"arena {width_mm}x{depth_mm} mm with {guard_mm} mm rails leaves no room for a "
            f"robot of radius {body_radius_mm} mm"
        )
    return Rect(-mx, -my, mx, my)


CLEARANCE_MM = 5.0  # the coverage path keeps the body this far off the rails


def sweep_area(
    width_mm: float,
    depth_mm: float,
    guard_mm: float,
    body_radius_mm: float,
    clearance_mm: float = CLEARANCE_MM,
) -> Rect:
    """Where the coverage path takes the robot centre: `reachable` inset by a clearance,
    so heading corrections and turns near a lane's end never push the body into a rail."""
    a = reachable(width_mm, depth_mm, guard_mm, body_radius_mm)
    mx, my = a.x1 - clearance_mm, a.y1 - clearance_mm
    if mx <= 0 or my <= 0:
        raise ValueError(
            f"arena {width_mm}x{depth_mm} mm with {guard_mm} mm rails leaves no room for a "
            f"robot of radius {body_radius_mm} mm to drive {clearance_mm} mm clear of the rails"
        )
    return Rect(-mx, -my, mx, my)


def boustrophedon(area: Rect, lane_mm: float, along_x: bool = True) -> list[tuple[float, float]]:
    """Back-and-forth lanes that pass every point of `area` within lane_mm/2."""
    span = (area.y1 - area.y0) if along_x else (area.x1 - area.x0)
    n = max(1, math.ceil(span / lane_mm))
    pts: list[tuple[float, float]] = []
    for i in range(n + 1):
        c = (area.y0 if along_x else area.x0) + span * i / n
        a, b = (area.x0, area.x1) if along_x else (area.y0, area.y1)
        if i % 2:
            a, b = b, a
        pts += [(a, c), (b, c)] if along_x else [(c, a), (c, b)]
    return pts


def coverage_path(area: Rect, lane_mm: float) -> list[tuple[float, float]]:
    """Lanes along x, then along y: crossing passes vary the heading at each place."""
    return boustrophedon(area, lane_mm, True) + boustrophedon(area, lane_mm, False)


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class WaypointFollower:
    """Turn in place towards the next waypoint, then drive with heading correction.
    Loops over the path forever; `laps` counts completed passes."""

    def __init__(
        self,
        path: list[tuple[float, float]],
        speed_mm_s: float,
        axle_mm: float,
        reach_mm: float = 4.0,
        lookahead_mm: float = 25.0,
    ) -> None:
        if not path:
            raise ValueError("empty path")
        self.path = path
        self.speed = speed_mm_s
        self.axle = axle_mm
        self.reach = reach_mm
        self.lookahead = lookahead_mm
        self.index = 0
        self.laps = 0

    def _aim(self, pose: Pose, tx: float, ty: float, dist: float) -> tuple[float, float]:
        """A point `lookahead_mm` ahead on the segment from the previous waypoint to the
        target: steering at it holds the lane (the cross-track error turns into a heading
        error), where steering at the far end lets a slipping robot drift sideways
        into a rail along a lane that runs beside it."""
        px, py = self.path[self.index - 1]
        sx, sy = tx - px, ty - py
        length = math.hypot(sx, sy)
        if length < 1e-6 or dist <= self.lookahead:
            return tx, ty
        ux, uy = sx / length, sy / length
        along = (pose.x_mm - px) * ux + (pose.y_mm - py) * uy + self.lookahead
        along = min(max(along, 0.0), length)
        return px + ux * along, py + uy * along

    def command(self, pose: Pose) -> tuple[float, float]:
        """Wheel speeds (left, right) in mm/s for the current pose estimate."""
        for _ in range(len(self.path)):
            tx, ty = self.path[self.index]
            dx, dy = tx - pose.x_mm, ty - pose.y_mm
            dist = math.hypot(dx, dy)
            if dist > self.reach:
                break
            self.index += 1
            if self.index >= len(self.path):
                self.index = 0
                self.laps += 1
        ax, ay = self._aim(pose, tx, ty, dist)
        bearing = math.atan2(-(ay - pose.y_mm), ax - pose.x_mm)  # visual-CCW convention
        err = wrap_angle(bearing - pose.heading_rad)
        turn_speed = 0.5 * self.speed
        # turn in place until nearly on course: driving off with a large heading error
        # swings the body sideways off the lane (into a rail at the arena edge)
        if abs(err) > math.radians(8):
            w = math.copysign(turn_speed, err)
            return -w, w
        v = min(self.speed, 2.0 * dist + 5.0)
        omega = 3.0 * err  # rad/s
        dv = omega * self.axle / 2
        return v - dv, v + dv
