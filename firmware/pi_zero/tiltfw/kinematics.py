"""Three-leg inverse and forward kinematics of the tilt platform.

Geometry (base frame: z up, x towards azimuth 0°, azimuths counter-clockwise):
legs at azimuths a_i = 90°, 210°, 330°. Servo shaft i sits on the base at
radius `base_radius_mm`; its horn (length L1) swings in the vertical plane
through the leg's azimuth and points outwards at horn angle 0 (positive = tip
up). A rod (length L2, ball joints at both ends) joins the horn tip to joint i
under the dish at radius `platform_radius_mm`. The dish is kept from yawing or
sliding by the platform's centre guide, so its pose has three degrees of
freedom: tilt τ, direction φ (the azimuth it slopes down towards) and heave h.

The dish rotates by τ about the horizontal axis k = (−sin φ, cos φ, 0), which
gives exactly the joint heights of the hardware notes,
z_i = h − r·sin τ·cos(a_i − φ), and the horn angle per leg then follows from
the standard rotary-actuator Stewart closed form (Yeok-c/Stewart_Py):
    l = P_i − B_i,  g = |l|² − (L2² − L1²),  e = 2·L1·l_z,
    f = 2·L1·(cos β·l_x + sin β·l_y),  α = asin(g / √(e² + f²)) − atan2(f, e)
where β is the horn's azimuth. |asin argument| > 1 means the rod cannot reach
the joint: the pose is unreachable and is rejected, never clipped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tiltfw import vec

LEG_AZIMUTHS_DEG: tuple[float, float, float] = (90.0, 210.0, 330.0)

Angles3 = tuple[float, float, float]


class Unreachable(ValueError):
    """The pose cannot be reached by the linkage (or by a servo's pulse range)."""

    def __init__(self, message: str, leg: int | None = None) -> None:
        super().__init__(message)
        self.leg = leg


@dataclass(frozen=True)
class Geometry:
    platform_radius_mm: float = 45.0  # r: dish joints from the centre
    base_radius_mm: float = 45.0  # servo shafts from the centre
    horn_mm: float = 20.0  # L1
    rod_mm: float = 60.0  # L2

    def __post_init__(self) -> None:
        for name in ("platform_radius_mm", "base_radius_mm", "horn_mm", "rod_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"geometry.{name} must be a positive number, got {v!r}")
        reach = self.platform_radius_mm - self.base_radius_mm - self.horn_mm
        if abs(reach) >= self.rod_mm:
            raise ValueError("geometry: the rod is too short to reach the dish at level")

    @property
    def home_height_mm(self) -> float:
        """Dish joint height above the servo shafts when level, heave 0 and every
        horn horizontal; that makes horn angle 0 the calibration reference."""
        reach = self.platform_radius_mm - self.base_radius_mm - self.horn_mm
        return math.sqrt(self.rod_mm**2 - reach**2)


@dataclass(frozen=True)
class Pose:
    tilt_deg: float = 0.0  # >= 0
    direction_deg: float = 0.0  # azimuth the dish slopes down towards, [0, 360)
    heave_mm: float = 0.0

    @staticmethod
    def from_tilt_vector(tx: float, ty: float, heave_mm: float = 0.0) -> Pose:
        """(tx, ty) = τ·(cos φ, sin φ) in radians: the smooth parametrisation."""
        tilt = math.hypot(tx, ty)
        direction = wrap360(math.degrees(math.atan2(ty, tx))) if tilt > 0 else 0.0
        return Pose(math.degrees(tilt), direction, heave_mm)

    def tilt_vector(self) -> tuple[float, float]:
        t = math.radians(self.tilt_deg)
        p = math.radians(self.direction_deg)
        return (t * math.cos(p), t * math.sin(p))


def wrap360(deg: float) -> float:
    """[0, 360): a bare `% 360` maps −1e-15 to 360.0."""
    d = deg % 360.0
    return 0.0 if d >= 360.0 else d


def normalized(tilt_deg: float, direction_deg: float, heave_mm: float = 0.0) -> Pose:
    """A negative tilt is the same slope the other way round."""
    if tilt_deg < 0:
        tilt_deg, direction_deg = -tilt_deg, direction_deg + 180.0
    return Pose(tilt_deg, wrap360(direction_deg), heave_mm)


def dish_rotation(tx: float, ty: float) -> vec.Mat3:
    """Rotation of the dish for tilt vector (tx, ty): by τ about k = (−sin φ, cos φ, 0),
    i.e. rotation vector (−ty, tx, 0)."""
    return vec.rotation_from_vector((-ty, tx, 0.0))


def _leg_anchors(geo: Geometry) -> tuple[tuple[vec.Vec3, vec.Vec3, float], ...]:
    out = []
    for a_deg in LEG_AZIMUTHS_DEG:
        a = math.radians(a_deg)
        c, s = math.cos(a), math.sin(a)
        base = (geo.base_radius_mm * c, geo.base_radius_mm * s, 0.0)
        joint = (geo.platform_radius_mm * c, geo.platform_radius_mm * s, 0.0)
        out.append((base, joint, a))  # horn azimuth β = leg azimuth (outwards)
    return tuple(out)


def joint_positions(
    tx: float, ty: float, heave_mm: float, geo: Geometry
) -> tuple[vec.Vec3, vec.Vec3, vec.Vec3]:
    rot = dish_rotation(tx, ty)
    centre = (0.0, 0.0, geo.home_height_mm + heave_mm)
    pts = [vec.add(centre, vec.mat_vec(rot, joint)) for _, joint, _ in _leg_anchors(geo)]
    return (pts[0], pts[1], pts[2])


def _horn_angles_rad(tx: float, ty: float, heave_mm: float, geo: Geometry) -> Angles3:
    l1, l2 = geo.horn_mm, geo.rod_mm
    joints = joint_positions(tx, ty, heave_mm, geo)
    out = []
    for i, ((base, _, beta), p) in enumerate(zip(_leg_anchors(geo), joints)):
        lx, ly, lz = vec.sub(p, base)
        g = lx * lx + ly * ly + lz * lz - (l2 * l2 - l1 * l1)
        e = 2.0 * l1 * lz
        f = 2.0 * l1 * (math.cos(beta) * lx + math.sin(beta) * ly)
        arg = g / math.hypot(e, f)
        if not -1.0 <= arg <= 1.0:
            raise Unreachable(
                f"leg {i} (azimuth {LEG_AZIMUTHS_DEG[i]:.0f}°) cannot reach its joint: "
                f"asin argument {arg:.3f} is outside [-1, 1]",
                leg=i,
            )
        out.append(math.asin(arg) - math.atan2(f, e))
    return (out[0], out[1], out[2])


def horn_angles(pose: Pose, geo: Geometry) -> Angles3:
    """Inverse kinematics: pose → horn angle of each leg in degrees (0 = horizontal)."""
    tx, ty = pose.tilt_vector()
    rad = _horn_angles_rad(tx, ty, pose.heave_mm, geo)
    return (math.degrees(rad[0]), math.degrees(rad[1]), math.degrees(rad[2]))


def horn_tip(leg: int, horn_deg: float, geo: Geometry) -> vec.Vec3:
    base, _, beta = _leg_anchors(geo)[leg]
    a = math.radians(horn_deg)
    return vec.add(
        base,
        (
            geo.horn_mm * math.cos(a) * math.cos(beta),
            geo.horn_mm * math.cos(a) * math.sin(beta),
            geo.horn_mm * math.sin(a),
        ),
    )


def pose_from_horn_angles(
    angles_deg: Sequence[float], geo: Geometry, guess: Pose | None = None
) -> Pose:
    """Forward kinematics by Newton's method on (tx, ty, h): the closed form only goes
    one way. Converges in 3-5 steps from the previous pose; the fakes use it to work
    out where the servos really put the dish. Near the edge of the workspace a full
    Newton step can land on an unreachable pose, so steps are halved until they don't."""
    target = [math.radians(a) for a in angles_deg]
    g = guess or Pose()
    x = [*g.tilt_vector(), g.heave_mm]

    def residual(p: list[float]) -> list[float]:
        f = _horn_angles_rad(p[0], p[1], p[2], geo)
        return [f[0] - target[0], f[1] - target[1], f[2] - target[2]]

    h = 1e-7
    r0 = residual(x)  # raises if even the starting guess is out of reach
    for _ in range(40):
        if max(abs(r) for r in r0) < 1e-11:
            return Pose.from_tilt_vector(x[0], x[1], x[2])
        cols = []
        for j in range(3):
            xp = list(x)
            xp[j] += h
            try:
                rp = residual(xp)
                cols.append(((rp[0] - r0[0]) / h, (rp[1] - r0[1]) / h, (rp[2] - r0[2]) / h))
            except Unreachable:  # at the edge: difference backwards instead
                xp[j] -= 2 * h
                rp = residual(xp)
                cols.append(((r0[0] - rp[0]) / h, (r0[1] - rp[1]) / h, (r0[2] - rp[2]) / h))
        dx = vec.solve3(vec.transpose((cols[0], cols[1], cols[2])), (r0[0], r0[1], r0[2]))
        lam = 1.0
        while True:
            xn = [x[i] - lam * dx[i] for i in range(3)]
            try:
                rn = residual(xn)
                break
            except Unreachable:
                lam /= 2.0
                if lam < 1e-6:
                    raise
        x, r0 = xn, rn
    raise Unreachable(f"forward kinematics did not converge for horn angles {list(angles_deg)}")
