"""Motion compensation: the UV frame's markers carried to the white frame's time.

The label belongs to the white frame, exposed one frame period before or after
its UV frame; the dish moves 2-7 px in that time at 80 mm/s. In order of
preference, the motion comes from:

1. ``interpolated`` / ``extrapolated``: another UV frame's markers, on the white
   frame's other side, else beyond the UV frame (nearest first): keypoint by
   keypoint, in time. A helper must carry the grasp point; keypoints it lacks
   move with the grasp point.
2. ``silhouette``: the dish's own track in the white frames, from the centre of
   this white frame's dish outline and of a neighbouring white frame's.
3. ``odometry``: the robot's recorded pose (position and heading) at both
   times, at the camera height's scale (pixels per mm at the dish top).
4. ``uncompensated``: none of these; the pipeline keeps such a label out of
   the dataset unless asked to keep it.

A step further than a dish can move in the time is a different marker (or a
glitch), never motion.

Interpolating in time assumes the dish moves at constant velocity between the UV
frames, two frame periods apart. It does not when the robot turns on the spot
while the platform is tilted (the dish top whirls about the tilt pivot) or the
closed-loop planner changes the wheel speeds from one frame to the next: linear
interpolation was then 0.27 px off at the median and 1.6 px at p99 on the
README's session. Where the rig recorded its state (robot pose, tilt, camera
height) the interpolated label gets a second-order correction from it
(`StateModel.curvature`): the recorded motion's own departure from a straight
line over the same times. The correction needs the geometry only roughly: it is
the difference of a model with itself, so an error in the model's scale scales
only the small curvature term.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

from rig.annotate.keypoints import Keypoints

Point = tuple[float, float, int]
UvLookup = Callable[[int], tuple[float, Keypoints] | None]
CentreLookup = Callable[[int], tuple[float, tuple[float, float]] | None]
PoseAt = Callable[[float], tuple[float, float, float] | None]  # x_mm, y_mm, heading_deg

HELPER_SEQS = 3  # how many frames away a helper UV frame may be
HELPER_PERIODS = 2.5  # and how far in time from the frame it helps with
SILHOUETTE_SEQS = 4  # how far a neighbouring white frame may be

CURVATURE_MAX_PERIODS = 0.5  # a correction larger than this fraction of a step is bad state
# The model must predict the detected step between the UV frames this well to be used
AGREE_PX = 0.75
AGREE_FRAC = 0.25

METHODS = ("interpolated", "extrapolated", "silhouette", "odometry", "uncompensated")


@dataclass(frozen=True)
class Carried:
    points: tuple[Point, ...]  # the keypoints at the white frame's time
    interp: str  # one of METHODS


@dataclass(frozen=True)
class PairTimes:
    white_seq: int
    uv_seq: int
    white_t: float
    uv_t: float
    period: float
    radius_px: float  # the dish's expected radius: bounds a plausible step

    def max_step(self, dt: float) -> float:
        return max(3.0, 0.35 * self.radius_px) * max(1.0, abs(dt) / self.period)


@dataclass(frozen=True)
class RigState:
    """The rig's recorded state at one instant, interpolated between its samples."""

    x_mm: float  # robot on the platform: x right, y down (image-aligned), as the rig records it
    y_mm: float
    heading_deg: float  # counter-clockwise as seen from the camera
    tilt_x_deg: float  # tilt vector (tilt * cos, tilt * sin of its direction), platform-relative
    tilt_y_deg: float
    camera_height_mm: float


StateAt = Callable[[float], RigState | None]


@dataclass(frozen=True)
class StateModel:
    """Where the dish top's centre is in the image for a recorded rig state.

    The dish stands on the robot's tilt platform, which turns with the robot; the
    markers sit on its top, ``top_mm`` above where it stands, so a tilt moves them
    by top_mm * sin(tilt) towards the tilt's direction. Pinhole camera looking
    straight down, the platform's origin under the principal point (the rig's
    convention, rig.robots.kinematics).
    """

    state_at: StateAt
    fx: float
    fy: float
    cx: float
    cy: float
    top_mm: float
    image_delay_s: float  # from a frame's timestamp (exposure start) to the instant it shows

    def grasp_px(self, t: float) -> tuple[float, float] | None:
        s = self.state_at(t + self.image_delay_s)
        if s is None:
            return None
        tau = math.radians(math.hypot(s.tilt_x_deg, s.tilt_y_deg))
        phi = math.atan2(s.tilt_y_deg, s.tilt_x_deg) + math.radians(s.heading_deg)
        lean = self.top_mm * math.sin(tau)
        x = s.x_mm + lean * math.cos(phi)
        y = s.y_mm - lean * math.sin(phi)  # a direction at angle a is (cos a, -sin a)
        depth = s.camera_height_mm - self.top_mm
        if depth <= 1.0:
            return None
        out = (self.cx + self.fx * x / depth, self.cy + self.fy * y / depth)
        return out if all(math.isfinite(v) for v in out) else None

    def curvature(
        self, p: PairTimes, t_h: float, seen: tuple[float, float]
    ) -> tuple[float, float] | None:
        """The model at the white frame's time minus its linear interpolation from the
        UV frame's and the helper's times: what interpolating in time misses. `seen` is
        the grasp point's step from the UV frame to the helper as detected: a model that
        does not predict it (another frame's odometry, a wrong tilt convention) is no
        evidence of the curvature either, and gives None."""
        m_w, m_u, m_h = self.grasp_px(p.white_t), self.grasp_px(p.uv_t), self.grasp_px(t_h)
        if m_w is None or m_u is None or m_h is None or t_h == p.uv_t:
            return None
        miss = math.hypot(m_h[0] - m_u[0] - seen[0], m_h[1] - m_u[1] - seen[1])
        if miss > AGREE_PX + AGREE_FRAC * math.hypot(*seen):
            return None
        a = (p.white_t - p.uv_t) / (t_h - p.uv_t)
        dx = m_w[0] - (m_u[0] + a * (m_h[0] - m_u[0]))
        dy = m_w[1] - (m_u[1] + a * (m_h[1] - m_u[1]))
        if math.hypot(dx, dy) > CURVATURE_MAX_PERIODS * p.max_step(t_h - p.uv_t):
            return None
        return dx, dy


def uv_helpers(p: PairTimes, lookup: UvLookup) -> Iterator[tuple[float, Keypoints]]:
    """UV frames on the white frame's other side, then beyond the UV frame, nearest first."""
    sign = 1 if p.white_seq > p.uv_seq else -1
    for s in range(p.white_seq + sign, p.white_seq + (HELPER_SEQS + 1) * sign, sign):
        h = lookup(s)
        if h is not None and abs(h[0] - p.white_t) <= HELPER_PERIODS * p.period:
            yield h
    d = -sign
    for s in range(p.uv_seq + d, p.uv_seq + (HELPER_SEQS + 1) * d, d):
        h = lookup(s)
        if h is not None and abs(h[0] - p.uv_t) <= HELPER_PERIODS * p.period:
            yield h


def _shift_rest(pts: list[Point], moved: set[int], dx: float, dy: float) -> tuple[Point, ...]:
    """Visible keypoints not carried yet move by (dx, dy)."""
    return tuple(
        (x + dx, y + dy, v) if (v > 0 and i not in moved) else (x, y, v)
        for i, (x, y, v) in enumerate(pts)
    )


def by_uv(kp: Keypoints, p: PairTimes, helper: tuple[float, Keypoints]) -> Carried | None:
    t_h, hk = helper
    if t_h == p.uv_t:
        return None
    a = (p.white_t - p.uv_t) / (t_h - p.uv_t)
    step = p.max_step(t_h - p.uv_t)
    pts = list(kp.points)
    moved: set[int] = set()
    for i, ((x, y, v), (hx, hy, hv)) in enumerate(zip(kp.points, hk.points, strict=False)):
        if v > 0 and hv > 0 and math.hypot(hx - x, hy - y) <= step:
            pts[i] = (x + a * (hx - x), y + a * (hy - y), v)
            moved.add(i)
    g = len(pts) - 1
    if g not in moved:
        return None
    dx, dy = pts[g][0] - kp.points[g][0], pts[g][1] - kp.points[g][1]
    return Carried(
        _shift_rest(pts, moved, dx, dy), "interpolated" if 0 <= a <= 1 else "extrapolated"
    )


def by_silhouette(
    kp: Keypoints, p: PairTimes, own: tuple[float, float] | None, centres: CentreLookup
) -> Carried | None:
    """The white frames' dish centres give the dish's velocity at the white frame:
    a central difference over the nearest white frames on both sides when there
    are, else a one-sided one from this white frame's own centre."""
    near: dict[int, tuple[float, tuple[float, float]]] = {}
    for k in range(1, SILHOUETTE_SEQS + 1):
        for s in (p.white_seq - k, p.white_seq + k):
            c = centres(s)
            if c is not None and c[0] != p.white_t:
                near[s] = c
    before = [s for s in sorted(near) if s < p.white_seq]
    after = [s for s in sorted(near) if s > p.white_seq]
    ends: tuple[tuple[float, tuple[float, float]], tuple[float, tuple[float, float]]] | None = None
    if before and after:
        ends = (near[before[-1]], near[after[0]])
    elif own is not None and (before or after):
        other = near[before[-1]] if before else near[after[0]]
        ends = ((p.white_t, own), other) if other[0] > p.white_t else (other, (p.white_t, own))
    if ends is None:
        return None
    (t0, (x0, y0)), (t1, (x1, y1)) = ends
    if t1 <= t0 or math.hypot(x1 - x0, y1 - y0) > p.max_step(t1 - t0):
        return None
    f = (p.white_t - p.uv_t) / (t1 - t0)
    return Carried(_shift_rest(list(kp.points), set(), f * (x1 - x0), f * (y1 - y0)), "silhouette")


def by_odometry(
    kp: Keypoints,
    p: PairTimes,
    pose_at: PoseAt,
    px_per_mm: float | None,
    state: StateModel | None = None,
) -> Carried | None:
    """The robot's pose change between the two exposures, as seen at the dish top:
    the grasp point (the dish's centre, over the robot) moves with the robot, the
    other keypoints also turn about it with the heading. With the whole recorded
    state (`state`), the grasp point moves as the model of it does: the tilt's lean
    and the camera's height too."""
    if not px_per_mm or px_per_mm <= 0:
        return None
    a, b = pose_at(p.uv_t), pose_at(p.white_t)
    if a is None or b is None:
        return None
    dx, dy = (b[0] - a[0]) * px_per_mm, (b[1] - a[1]) * px_per_mm
    m_u = state.grasp_px(p.uv_t) if state is not None else None
    m_w = state.grasp_px(p.white_t) if state is not None else None
    if m_u is not None and m_w is not None:
        dx, dy = m_w[0] - m_u[0], m_w[1] - m_u[1]
    if not (math.isfinite(dx) and math.isfinite(dy)):
        return None
    if math.hypot(dx, dy) > p.max_step(p.white_t - p.uv_t):
        return None
    turn = math.radians(b[2] - a[2]) if math.isfinite(a[2]) and math.isfinite(b[2]) else 0.0
    c, s = math.cos(turn), math.sin(turn)
    gx, gy, _ = kp.points[-1]
    out: list[Point] = []
    for x, y, v in kp.points:
        if v <= 0:
            out.append((x, y, v))
            continue
        ox, oy = x - gx, y - gy  # counter-clockwise as seen in the image (y down)
        out.append((gx + dx + ox * c + oy * s, gy + dy - ox * s + oy * c, v))
    return Carried(tuple(out), "odometry")


def compensate(
    kp: Keypoints,
    p: PairTimes,
    uv_lookup: UvLookup,
    own_centre: tuple[float, float] | None,
    centres: CentreLookup,
    pose_at: PoseAt,
    px_per_mm: float | None,
    state: StateModel | None = None,
) -> Carried:
    for h in uv_helpers(p, uv_lookup):
        c = by_uv(kp, p, h)
        if c is not None:
            g, hg = kp.points[-1], h[1].points[-1]
            seen = (hg[0] - g[0], hg[1] - g[1])
            corr = state.curvature(p, h[0], seen) if state is not None else None
            if corr is None:
                return c
            dx, dy = corr
            pts = tuple((x + dx, y + dy, v) if v > 0 else (x, y, v) for x, y, v in c.points)
            return replace(c, points=pts)
    c = by_silhouette(kp, p, own_centre, centres)
    if c is None:
        c = by_odometry(kp, p, pose_at, px_per_mm, state)
    return c if c is not None else Carried(tuple(kp.points), "uncompensated")
