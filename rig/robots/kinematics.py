"""Differential-drive kinematics in the rig's platform frame.

Platform frame: origin under the optical axis, x right and y down as in the
image, angles counter-clockwise as seen in the image (from above), so a
heading psi points along (cos psi, -sin psi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# Published geometry; calibrate on the rig (facts in shared/hardware/*.md).
AXLE_MM = {"epuck2": 53.0, "khepera4": 105.4}
MAX_SPEED_MM_S = {"epuck2": 128.0, "khepera4": 813.0}
BODY_RADIUS_MM = {"epuck2": 37.0, "khepera4": 70.0}
BODY_HEIGHT_MM = {"epuck2": 45.0, "khepera4": 58.0}
TILT_PLATFORM_HEIGHT_MM = 45.0


@dataclass(frozen=True)
class Pose:
    x_mm: float
    y_mm: float
    heading_rad: float

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.heading_rad)


def integrate(pose: Pose, d_left_mm: float, d_right_mm: float, axle_mm: float) -> Pose:
    """Advance a pose by wheel travel, exact for constant wheel speeds over the step."""
    d = 0.5 * (d_left_mm + d_right_mm)
    dpsi = (d_right_mm - d_left_mm) / axle_mm
    if abs(dpsi) < 1e-9:
        mid = pose.heading_rad
        chord = d
    else:
        mid = pose.heading_rad + dpsi / 2
        chord = 2 * d / dpsi * math.sin(dpsi / 2)
    return Pose(
        pose.x_mm + chord * math.cos(mid),
        pose.y_mm - chord * math.sin(mid),
        pose.heading_rad + dpsi,
    )


class Odometry:
    """Pose from continuous wheel odometry, as the PC sees it (no ground truth)."""

    def __init__(self, start: Pose, axle_mm: float) -> None:
        self.pose = start
        self.axle_mm = axle_mm
        self._last: tuple[float, float] | None = None

    def update(self, left_mm: float, right_mm: float) -> Pose:
        if self._last is not None:
            self.pose = integrate(
                self.pose, left_mm - self._last[0], right_mm - self._last[1], self.axle_mm
            )
        self._last = (left_mm, right_mm)
        return self.pose

    def rebase(self) -> None:
        """Keep the pose, forget the last wheel reading: a reconnected robot counts
        its wheels afresh, and that jump is not motion."""
        self._last = None
