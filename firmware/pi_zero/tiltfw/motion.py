"""Where the dish should be and how fast it may get there.

The commanded pose moves towards the target at no more than the slew rate,
along a straight line in tilt-vector space (τ·(cos φ, sin φ)): the shortest
way, smooth through level, and the same rate whatever the direction. Every
pose is checked for reachability (linkage and pulse windows) before it is
accepted as a target, and again on every step on the way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from tiltfw.calibration import ServoCal, pulses_for
from tiltfw.kinematics import Geometry, Pose, Unreachable, horn_angles

Pulses = tuple[float, float, float]


class Motion:
    def __init__(
        self,
        geometry: Geometry,
        servos: Sequence[ServoCal],
        default_rate_dps: float,
        heave_rate_mm_s: float,
    ) -> None:
        self._geometry = geometry
        self._servos = tuple(servos)
        self._heave_rate = heave_rate_mm_s
        self.rate_dps = default_rate_dps
        self._cmd = (0.0, 0.0, 0.0)  # commanded (tx, ty) in radians, heave mm
        self._tgt = (0.0, 0.0, 0.0)
        self._target_pose = Pose()
        self.fault: str | None = None
        # Level must be reachable, or the calibration is nonsense: fail at start-up.
        self.pulses: Pulses = self.pulses_for(Pose())

    def pulses_for(self, pose: Pose) -> Pulses:
        """Raises Unreachable if the linkage or a servo's pulse window can't make it."""
        return pulses_for(horn_angles(pose, self._geometry), self._servos)

    @property
    def commanded(self) -> Pose:
        pose = Pose.from_tilt_vector(*self._cmd)
        if pose.tilt_deg < 1e-9:
            # Direction is undefined at level: report the one the target asked for.
            return Pose(0.0, self._target_pose.direction_deg, pose.heave_mm)
        return pose

    @property
    def target(self) -> Pose:
        return self._target_pose

    @property
    def moving(self) -> bool:
        return self._cmd != self._tgt

    def eta_s(self) -> float:
        d_tilt = math.degrees(math.hypot(self._tgt[0] - self._cmd[0], self._tgt[1] - self._cmd[1]))
        d_heave = abs(self._tgt[2] - self._cmd[2])
        return max(d_tilt / self.rate_dps, d_heave / self._heave_rate)

    def set_target(self, pose: Pose, rate_dps: float) -> Pulses:
        pulses = self.pulses_for(pose)  # raises before anything changes
        tx, ty = pose.tilt_vector()
        self._tgt = (tx, ty, pose.heave_mm)
        self._target_pose = pose
        self.rate_dps = rate_dps
        self.fault = None
        return pulses

    def level(self, rate_dps: float) -> None:
        self.set_target(Pose(0.0, self._target_pose.direction_deg, 0.0), rate_dps)

    def reset_to_level(self) -> None:
        """Forget where we were (servos relaxed): next energise starts from level."""
        self._cmd = self._tgt = (0.0, 0.0, 0.0)
        self._target_pose = Pose(0.0, self._target_pose.direction_deg, 0.0)
        self.pulses = self.pulses_for(Pose())

    def step(self, dt: float) -> Pulses:
        if not self.moving or dt <= 0:
            return self.pulses
        max_tilt = math.radians(self.rate_dps) * dt
        dx, dy = self._tgt[0] - self._cmd[0], self._tgt[1] - self._cmd[1]
        dist = math.hypot(dx, dy)
        if dist <= max_tilt:
            tx, ty = self._tgt[0], self._tgt[1]
        else:
            tx, ty = self._cmd[0] + dx * max_tilt / dist, self._cmd[1] + dy * max_tilt / dist
        max_heave = self._heave_rate * dt
        dh = self._tgt[2] - self._cmd[2]
        h = self._cmd[2] + max(-max_heave, min(max_heave, dh))
        nxt = (tx, ty, h)
        try:
            self.pulses = self.pulses_for(Pose.from_tilt_vector(*nxt))
        except Unreachable as e:
            # The straight path left the workspace between two reachable ends:
            # stop where we are rather than push the linkage.
            self.fault = f"stopped on the way to the target: {e}"
            self._tgt = self._cmd
            self._target_pose = self.commanded
            return self.pulses
        self._cmd = nxt
        return self.pulses
