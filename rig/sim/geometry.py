"""Geometry of the twin world: the dish as a surface of revolution, its markers,
the tilt rotation and the top-down pinhole projection.

Platform frame as in rig.robots.kinematics: x right, y down (image-aligned),
z up, angles counter-clockwise as seen from the camera, a direction at angle a
is (cos a, -sin a, 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import Dish

RINGS = 32
SEGMENTS = 96
MARKER_RADIUS_MM = 3.0
INDEX_MARKER_AREA = 2.0  # kp0 and kp4 are this much larger, so ring order survives rotation
RIM_MARKER_HEIGHT = 0.72  # of the dish height: where the "rim" markers sit on the wall


def direction(a: np.ndarray | float) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return np.stack([np.cos(a), -np.sin(a), np.zeros_like(a)], axis=-1)


def cross3(
    a: np.ndarray | tuple[float, float, float], b: np.ndarray | tuple[float, float, float]
) -> np.ndarray:
    """a × b of two 3-vectors with the same float64 operations as np.cross, without
    its generality (it is called a dozen times a frame)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def tilt_matrix(tilt_deg: float, direction_deg: float) -> np.ndarray:
    """Rotation taking the dish's up axis to n = sin(tau)·d(phi) + cos(tau)·z:
    the dish slopes down towards azimuth phi."""
    tau = math.radians(tilt_deg)
    if abs(tau) < 1e-12:
        return np.eye(3)
    d = direction(math.radians(direction_deg))
    k = cross3((0.0, 0.0, 1.0), d)
    k /= np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(tau) * kx + (1 - math.cos(tau)) * (kx @ kx)


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    # visual-CCW rotation in the y-down frame
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Marker:
    position: np.ndarray  # dish frame, mm
    normal: np.ndarray  # dish frame, unit
    radius_mm: float
    ring: int  # index in the painter order it lies on (for occlusion)


class DishModel:
    """Rings from the rim (z=0, radius R) up to the flat top (z=H, the foot, radius r_top)."""

    def __init__(self, dish: Dish, rings: int = RINGS) -> None:
        self.dish = dish
        R = dish.diameter_mm / 2
        H = dish.height_mm
        rt = dish.top_diameter_mm / 2
        self.R, self.H, self.r_top = R, H, rt
        self.r_pick = dish.pick_rim_diameter_mm / 2
        u = np.linspace(0.0, 1.0, rings)
        self.z = H * u
        # elliptic wall: vertical at the rim, flattening into the top
        self.r = rt + (R - rt) * np.sqrt(np.clip(1 - u**2, 0, 1))
        # outward normal components of each ring (horizontal c, vertical s)
        dr_dz = np.gradient(self.r, self.z)
        n = np.stack([np.ones_like(dr_dz), -dr_dz], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        self.normal_c = n[:, 0]
        self.normal_s = n[:, 1]
        self.normal_c[-1], self.normal_s[-1] = 0.0, 1.0  # the top ring is the flat foot
        self.top_ring = rings - 1
        self.markers = self._markers()

    def radius_at(self, z: float) -> float:
        u = min(max(z / self.H, 0.0), 1.0)
        return self.r_top + (self.R - self.r_top) * math.sqrt(max(0.0, 1 - u * u))

    def _markers(self) -> list[Marker]:
        up = np.array([0.0, 0.0, 1.0])
        grasp = Marker(np.array([0.0, 0.0, self.H]), up, MARKER_RADIUS_MM, self.top_ring)
        if self.dish.keypoints != "nine":
            return [grasp]
        out: list[Marker] = []
        zr = RIM_MARKER_HEIGHT * self.H
        rr = self.radius_at(zr)
        ring = int(round(RIM_MARKER_HEIGHT * (len(self.z) - 1)))
        c, s = float(self.normal_c[ring]), float(self.normal_s[ring])
        for k in range(4):
            a = k * math.pi / 2
            d = direction(a)
            size = math.sqrt(INDEX_MARKER_AREA) if k == 0 else 1.0
            out.append(
                Marker(d * rr + np.array([0, 0, zr]), c * d + s * up, MARKER_RADIUS_MM * size, ring)
            )
        for k in range(4):
            a = k * math.pi / 2
            d = direction(a)
            size = math.sqrt(INDEX_MARKER_AREA) if k == 0 else 1.0
            out.append(
                Marker(
                    d * self.r_pick + np.array([0, 0, self.H]),
                    up,
                    MARKER_RADIUS_MM * size,
                    self.top_ring,
                )
            )
        out.append(grasp)
        return out


@dataclass(frozen=True)
class Pinhole:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def project(self, pts: np.ndarray, cam_height_mm: float) -> np.ndarray:
        """World points (..., 3) → pixels (..., 2); the camera looks straight down."""
        depth = cam_height_mm - pts[..., 2]
        if np.any(depth <= 1.0):
            raise ValueError("a point is at or above the camera")
        u = self.cx + self.fx * pts[..., 0] / depth
        v = self.cy + self.fy * pts[..., 1] / depth
        return np.stack([u, v], axis=-1)


@dataclass(frozen=True)
class DishPose:
    x_mm: float
    y_mm: float
    z_mm: float  # height of the dish rim plane's pivot above the platform
    yaw_rad: float
    tilt_deg: float
    tilt_direction_deg: float

    def transform(self) -> tuple[np.ndarray, np.ndarray]:
        rot = tilt_matrix(self.tilt_deg, self.tilt_direction_deg) @ yaw_matrix(self.yaw_rad)
        return rot, np.array([self.x_mm, self.y_mm, self.z_mm])
