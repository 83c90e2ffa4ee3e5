"""Rejected camera fixes that agree with each other: where the robot really is.

The pose filter (rig.track.fusion) gates out fixes too far from its estimate. When
its estimate is the one that is wrong (a robot put down elsewhere, moved or turned
while odometry was not looking), every fix is rejected, and consistently so: the
filter's own track over the fixes' times is dead-reckoned odometry, which is the
true path moved by one rotation and translation (the error of the start pose).
`Disagreement` keeps the latest rejected fixes beside the filter's estimate at
each fix's time, and `fit` finds that rigid motion (2-D Procrustes: the rotation
from the cross-covariance of the centred tracks, the translation between their
centroids). It is only trusted when the residual is small: an isolated clutter
fix, clutter that stands still while the odometry moves, or fixes that scatter,
leave a residual far above the tracker's millimetre."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Anchor:
    """The rigid motion that maps the filter's track onto the fixes: a point p of the
    track goes to R(theta)·(p − from_xy) + to_xy, the heading by −theta (rig's
    headings turn clockwise in the platform frame: rig.robots.kinematics)."""

    theta_rad: float
    from_xy: tuple[float, float]
    to_xy: tuple[float, float]
    rms_mm: float  # residual of the fit, per fix
    heading_sd_rad: float | None  # None: the track was too short to show a rotation
    fixes: int

    @property
    def heading_change_rad(self) -> float:
        return -self.theta_rad

    def apply(self, x: float, y: float) -> tuple[float, float]:
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        dx, dy = x - self.from_xy[0], y - self.from_xy[1]
        return self.to_xy[0] + c * dx - s * dy, self.to_xy[1] + s * dx + c * dy


class Disagreement:
    """The latest consecutive rejected fixes, each with the filter's estimate then."""

    def __init__(self) -> None:
        self._kept: deque[tuple[float, tuple[float, float], tuple[float, float]]] = deque()

    def __len__(self) -> int:
        return len(self._kept)

    def clear(self) -> None:
        self._kept.clear()

    def add(
        self, t: float, estimate: tuple[float, float], fix: tuple[float, float], keep: int
    ) -> None:
        self._kept.append((t, estimate, fix))
        while len(self._kept) > keep:
            self._kept.popleft()

    def fit(self, n: int, consistent_mm: float, turn_span_mm: float) -> Anchor | None:
        """The rigid motion of the last `n` kept fixes, if they agree within
        `consistent_mm` rms; the rotation only when the track's rms spread is at
        least `turn_span_mm` (a robot turning on the spot shows no rotation)."""
        if n < 1 or len(self._kept) < n:
            return None
        kept = list(self._kept)[-n:]
        e = np.array([k[1] for k in kept], dtype=float)
        f = np.array([k[2] for k in kept], dtype=float)
        return rigid_fit(e, f, consistent_mm, turn_span_mm)


def rigid_fit(
    e: np.ndarray, f: np.ndarray, consistent_mm: float, turn_span_mm: float
) -> Anchor | None:
    """The rotation and translation taking points `e` (n×2) onto `f`, or None when
    the residual's rms exceeds `consistent_mm`."""
    e_bar, f_bar = e.mean(axis=0), f.mean(axis=0)
    ec, fc = e - e_bar, f - f_bar
    spread = float(np.sqrt((ec**2).sum(axis=1).mean()))
    theta = 0.0
    if spread >= turn_span_mm:
        cross = float((ec[:, 0] * fc[:, 1] - ec[:, 1] * fc[:, 0]).sum())
        dot = float((ec * fc).sum())
        theta = math.atan2(cross, dot)
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    resid = fc - ec @ rot.T
    rms = float(np.sqrt((resid**2).sum(axis=1).mean()))
    if not rms <= consistent_mm:
        return None
    sd: float | None = None
    if spread >= turn_span_mm:
        # a rotation of the track by dθ moves its points by spread·dθ rms: the fit pins
        # it to about the residual over the spread, shrunk by √n fixes
        sd = max(rms, 0.5) / (spread * math.sqrt(len(e)))
    return Anchor(
        theta,
        (float(e_bar[0]), float(e_bar[1])),
        (float(f_bar[0]), float(f_bar[1])),
        rms,
        sd,
        len(e),
    )
