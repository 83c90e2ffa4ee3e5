"""Closed-loop coverage planning: send the robot, the camera and the tilt toward the
emptiest reachable bins (rig.coverage), greedily, one bin at a time.

The next bin is the one with pairs still missing that the rig reaches soonest: the
robot, the guide and the tilt move at once, so a bin costs the slowest of the three
moves; bins that hold fewer pairs win ties, and a bin the rig failed to fill in
time is put back at a penalty. Goals stay inside the sweep area (inside the guard
rails by the body radius and a clearance), the camera inside the guide's sweep
range, the tilt inside the platform's sweep and hardware limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.coverage import CoverageSpec, SweepEstimate
from rig.robots.coverage import Rect, WaypointFollower
from rig.robots.kinematics import Pose

ARRIVE_MM = 15.0  # the grasp point is well inside the goal cell within this
GIVE_UP_S = 12.0  # a bin not filled in this long is put back, at a penalty
STOP_MM = 3.0  # the robot stops this close to its goal
TURN_FAST_DEG = 20.0  # turns in place beyond this heading error run at the wheels' full speed
ALIGN_DEG = 3.0  # the robot drives off toward its goal within this of its bearing
EDGE_GAIN_S = 2.0  # toward an edge of the sweep area at most this x the distance left, per s


@dataclass(frozen=True)
class Limits:
    area: Rect  # where the dish centre may be sent
    robot_speed_mm_s: float
    guide_lo_mm: float  # guide positions (not camera heights)
    guide_hi_mm: float
    guide_speed_mm_s: float
    height_at_zero_mm: float
    tilt_max_deg: float  # 0: no tilt
    tilt_rate_dps: float
    turn_rate_rad_s: float = 1.0  # turning in place (the follower turns at half speed)


@dataclass(frozen=True)
class Goal:
    x_mm: float
    y_mm: float
    guide_mm: float
    tilt_deg: float


@dataclass(frozen=True)
class Bin:
    band: int
    tilt: int
    row: int
    col: int


class CoveragePlanner:
    def __init__(self, spec: CoverageSpec, estimate: SweepEstimate, limits: Limits) -> None:
        self.spec = spec
        self.estimate = estimate
        self.lim = limits
        self.target: Bin | None = None
        self.chosen_at = 0.0
        self.arrived_at: float | None = None
        self.penalty = np.zeros(estimate.count.counts.shape)
        # a standing robot makes few new pairs (without a tilt none; with one, the tilt
        # moves at most rate/fps per pair, at 30 °/s and 30 fps just dedup's 2°), so
        # the planner moves on as soon as it arrives and comes back for a bin still short
        self.dwell_s = 0.0
        self.bins_chosen = 0
        self.going_up = True

    # --- which bin next -------------------------------------------------------------------

    def _band_height(self, band: int, h_now: float) -> float:
        """The camera height to aim at in `band`: inside it, the camera keeps moving
        between the band's ends (a changing height makes new pairs, and the robot's
        goal follows it); outside, the nearer end."""
        lo, hi = self.spec.height_edges_mm[band], self.spec.height_edges_mm[band + 1]
        lim = self.lim
        lo = max(lo, lim.height_at_zero_mm + lim.guide_lo_mm)
        hi = min(hi, lim.height_at_zero_mm + lim.guide_hi_mm)
        margin = min(5.0, (hi - lo) / 4)
        lo, hi = lo + margin, hi - margin
        if not lo - 1.0 <= h_now <= hi + 1.0:
            return min(max(h_now, lo), hi)
        if h_now >= hi - 1.0:
            self.going_up = False
        elif h_now <= lo + 1.0:
            self.going_up = True
        return hi if self.going_up else lo

    def _tilt_target(self, tbin: int, tau_now: float) -> float:
        lo, hi = self.spec.tilt_edges_deg[tbin], self.spec.tilt_edges_deg[tbin + 1]
        top = min(hi, self.lim.tilt_max_deg)
        if top <= 0:
            return 0.0
        # inside the bin's middle half: far enough from 0 that turning the direction
        # moves the tilt vector, and from the edges that it stays in the bin
        q = (top - lo) / 4
        return min(max(tau_now, lo + q), top - q)

    def choose(self, t: float, pose: Pose, h_now: float, tau_now: float) -> Bin | None:
        need = self.estimate.count.need()
        idx = np.argwhere(need > 0)
        if not len(idx):
            self.target = None
            return None
        spec, lim = self.spec, self.lim
        band, tb, row, col = idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3]
        h_edges = np.asarray(spec.height_edges_mm)
        h_goal = np.clip(h_now, h_edges[band] + 1.0, h_edges[band + 1] - 1.0)
        u = (col + 0.5) * spec.width / spec.cells_x
        v = (row + 0.5) * spec.height / spec.cells_y
        d = np.maximum(1.0, h_goal - spec.grasp_z_mm)
        x = np.clip((u - spec.cx) * d / spec.fx, lim.area.x0, lim.area.x1)
        y = np.clip((v - spec.cy) * d / spec.fy, lim.area.y0, lim.area.y1)
        dist = np.hypot(x - pose.x_mm, y - pose.y_mm)
        # turning in place makes no new pairs, so a goal straight ahead is cheaper
        bearing = np.arctan2(-(y - pose.y_mm), x - pose.x_mm)  # visual-CCW, as the follower
        turn = np.abs((bearing - pose.heading_rad + np.pi) % (2 * np.pi) - np.pi)
        t_turn = np.where(dist > ARRIVE_MM, turn / lim.turn_rate_rad_s, 0.0)
        t_robot = dist / lim.robot_speed_mm_s + t_turn
        t_guide = np.abs(h_goal - h_now) / lim.guide_speed_mm_s
        t_edges = np.asarray(spec.tilt_edges_deg)
        tau_goal = np.clip(tau_now, t_edges[tb], t_edges[tb + 1])
        t_tilt = np.abs(tau_goal - tau_now) / max(lim.tilt_rate_dps, 1e-6)
        have = self.estimate.count.counts[band, tb, row, col]
        t_rig = np.maximum(t_guide, t_tilt)
        # a robot standing while the guide or the tilt catches up makes few new pairs:
        # that wait counts twice
        cost = np.maximum(t_robot, t_rig) + np.maximum(0.0, t_rig - t_robot) + 0.05 * have
        cost = cost + self.penalty[band, tb, row, col]
        i = int(np.argmin(cost))
        self.target = Bin(int(band[i]), int(tb[i]), int(row[i]), int(col[i]))
        self.chosen_at = t
        self.arrived_at = None
        self.bins_chosen += 1
        return self.target

    # --- where to go for it ---------------------------------------------------------------

    def goal(self, t: float, pose: Pose, h_now: float, tau_now: float) -> Goal | None:
        """The goal for this frame; picks a new bin when the current one is full, was
        dwelt on long enough, or could not be filled in time."""
        b = self.target
        if b is not None:
            full = self.estimate.count.need()[b.band, b.tilt, b.row, b.col] == 0
            stale = t - self.chosen_at > GIVE_UP_S
            dwelt = self.arrived_at is not None and t - self.arrived_at > self.dwell_s
            if stale:
                self.penalty[b.band, b.tilt, b.row, b.col] += GIVE_UP_S
            elif dwelt and not full:  # come back later, after the others
                self.penalty[b.band, b.tilt, b.row, b.col] += 1.0
            if full or stale or dwelt:
                b = None
        if b is None:
            b = self.choose(t, pose, h_now, tau_now)
            if b is None:
                return None
        spec, lim = self.spec, self.lim
        h = self._band_height(b.band, h_now)
        u, v = spec.cell_centre(b.row, b.col)
        # aim for where the cell's centre is at the camera's current height, so the
        # grasp point lands in the cell while the guide is still travelling
        h_lo, h_hi = spec.height_edges_mm[b.band], spec.height_edges_mm[b.band + 1]
        x, y = spec.position(u, v, min(max(h_now, h_lo), h_hi))
        x = min(max(x, lim.area.x0), lim.area.x1)
        y = min(max(y, lim.area.y0), lim.area.y1)
        tau = self._tilt_target(b.tilt, tau_now)
        in_band = spec.band_of(h_now) == b.band
        in_tilt = lim.tilt_max_deg <= 0 or spec.tilt_of(tau_now) == b.tilt
        if (
            self.arrived_at is None
            and math.hypot(x - pose.x_mm, y - pose.y_mm) < ARRIVE_MM
            and in_band
            and in_tilt
        ):
            self.arrived_at = t
        return Goal(x, y, h - lim.height_at_zero_mm, tau)


def drive(
    follower: WaypointFollower, pose: Pose, x: float, y: float, area: Rect | None = None
) -> tuple[float, float]:
    """Wheel speeds toward (x, y) at the follower's speed, for its axle; stopped within
    STOP_MM (a single-goal drive would otherwise spin on the spot chasing a point under
    its own centre). No wheel is ever sent faster than the follower's speed.

    Every pair should see the dish somewhere new, so the robot keeps moving: full
    speed until ARRIVE_MM from the goal (where the planner usually picks the next
    bin, so it need not slow down for each), and a turn keeps the dish centre moving
    as fast as the sweep area allows, the outer wheel at full speed (`steer`): the
    arc through the goal tangent to the heading (it arrives without stopping to
    turn), else a turn of one axle's radius (the dish at 2/3 speed) or a pivot on the
    inner wheel (1/2) until it faces the goal, each only where the whole arc is
    inside `area`, the sweep area; elsewhere, next to a rail, it turns in place, at
    the wheels' full speed until the last TURN_FAST_DEG. A robot nearly facing its
    goal takes the arc through it too, a nearly straight one: steering a straight
    leg by its heading error instead bows the path out by about the error times
    speed over gain (2 mm past the sweep area at 128 mm/s from 3°, along its edge),
    where the arc is checked before it is driven. Without `area` it drives off
    within ALIGN_DEG of the goal's bearing with a small heading correction."""
    dist = math.hypot(x - pose.x_mm, y - pose.y_mm)
    if dist < STOP_MM:
        return 0.0, 0.0
    speed, axle = follower.speed, follower.axle
    bearing = math.atan2(-(y - pose.y_mm), x - pose.x_mm)  # visual-CCW, as the follower
    err = (bearing - pose.heading_rad + math.pi) % (2 * math.pi) - math.pi
    v = speed if dist > ARRIVE_MM else min(speed, 2.0 * dist + 5.0)
    if area is not None:
        # a pose the camera fix put outside the area may still take an arc that goes
        # no further out than it is, or no arc would ever bring it back
        x0, x1 = min(area.x0, pose.x_mm), max(area.x1, pose.x_mm)
        y0, y1 = min(area.y0, pose.y_mm), max(area.y1, pose.y_mm)
        area = Rect(x0, y0, x1, y1)
        arc = steer(pose, x, y, err, dist, axle, area)
        if arc is not None:
            return arc_wheels(arc, min(v, edge_speed(pose, area)), axle)
    if abs(err) <= math.radians(ALIGN_DEG) and area is None:
        dv = 3.0 * err * axle / 2
        v = min(v, speed - abs(dv))  # the outer wheel at most at the robot's speed
        return v - dv, v + dv
    w = math.copysign(speed if abs(err) > math.radians(TURN_FAST_DEG) else 0.5 * speed, err)
    return -w, w


def edge_speed(pose: Pose, area: Rect) -> float:
    """The fastest the robot may drive along its heading so that it closes on each
    edge of `area` at most at EDGE_GAIN_S x the distance left (+ 5 mm/s), as it
    closes on a goal: the pose it steers by lags the truth by about its speed times
    the camera fix's delay, and slowing where the sweep area ends keeps that lag
    inside the area's clearance to the rails."""
    c, s = math.cos(pose.heading_rad), -math.sin(pose.heading_rad)  # platform x, y
    v = math.inf
    for comp, ahead, behind in (
        (c, area.x1 - pose.x_mm, pose.x_mm - area.x0),
        (s, area.y1 - pose.y_mm, pose.y_mm - area.y0),
    ):
        if abs(comp) > 1e-9:
            left = max(0.0, ahead if comp > 0 else behind)
            v = min(v, (EDGE_GAIN_S * left + 5.0) / abs(comp))
    return v


def arc_wheels(curvature: float, speed: float, axle: float) -> tuple[float, float]:
    """Wheel speeds (left, right) along an arc of signed curvature (1/mm, + turns
    visually counter-clockwise), the outer wheel at `speed`."""
    half = abs(curvature) * axle / 2
    inner = speed * (1 - half) / (1 + half)
    return (inner, speed) if curvature > 0 else (speed, inner)


def steer(
    pose: Pose, x: float, y: float, err: float, dist: float, axle: float, area: Rect
) -> float | None:
    """The curvature to turn toward (x, y) with, or None: turn in place. `err` is the
    goal's bearing off the heading (visual-CCW), `dist` its distance."""
    s = 1.0 if err > 0 else -1.0
    k_goal = 2 * math.sin(err) / dist  # the arc through the goal, tangent to the heading
    if abs(err) <= math.pi / 2:
        if abs(k_goal) < 1e-9:  # dead ahead: a straight leg, inside between its ends
            if area.contains(pose.x_mm, pose.y_mm) and area.contains(x, y):
                return 0.0
        elif _arc_inside(pose, k_goal, 2 * err, area):
            return k_goal
    for radius in (axle, axle / 2):
        # a tighter turn than the arc through the goal, so the goal stays outside its
        # circle and the robot comes to face it; then a straight leg, inside the
        # (convex) area between two points of it
        if 1 / radius <= abs(k_goal) + 1e-9:
            continue
        turn = _turn_to_face(pose, x, y, radius, s)
        if turn is not None and _arc_inside(pose, s / radius, s * turn, area):
            return s / radius
    return None


def _turn_to_face(pose: Pose, x: float, y: float, radius: float, s: float) -> float | None:
    """How far (rad, >= 0) the heading turns along a circle of `radius` to side `s`
    (+1 visual-CCW) before the robot faces (x, y); None if it never does (the goal
    inside the circle)."""
    dx, dy = x - pose.x_mm, y - pose.y_mm
    c, n = math.cos(pose.heading_rad), math.sin(pose.heading_rad)
    fwd = dx * c - dy * n
    side = s * (-dx * n - dy * c)  # toward the turn, in the robot's frame
    # on the circle (centre (0, R)) at turn phi, facing the goal: f sin phi + (R - side)
    # cos phi = R
    a, b = fwd, radius - side
    rho = math.hypot(a, b)
    if rho <= radius:
        return None
    beta = math.atan2(b, a)
    base = math.asin(radius / rho)
    best = None
    for phi in (base - beta, math.pi - base - beta):
        phi %= 2 * math.pi
        px, py = radius * math.sin(phi), radius * (1 - math.cos(phi))
        ahead = (fwd - px) * math.cos(phi) + (side - py) * math.sin(phi)
        if ahead > 0 and (best is None or phi < best):
            best = phi
    return best


def _arc_inside(pose: Pose, curvature: float, turn: float, area: Rect) -> bool:
    """Does the arc of signed `curvature` from `pose`, through a heading change of
    `turn` (same sign), keep the robot centre inside `area`? Exact: a circle's arc is
    furthest out at its ends and where its heading is a multiple of 90°."""
    psi0 = pose.heading_rad
    ends = [0.0, turn]
    lo, hi = sorted((psi0, psi0 + turn))
    q = math.ceil(lo / (math.pi / 2))
    while q * math.pi / 2 <= hi:
        ends.append(q * math.pi / 2 - psi0)
        q += 1
    for d in ends:
        # x(s) = x0 + (sin(psi0 + k s) - sin psi0) / k, y likewise with cos
        px = pose.x_mm + (math.sin(psi0 + d) - math.sin(psi0)) / curvature
        py = pose.y_mm + (math.cos(psi0 + d) - math.cos(psi0)) / curvature
        if not area.contains(px, py):
            return False
    return True
