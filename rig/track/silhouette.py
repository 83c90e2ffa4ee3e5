"""Where a dish at a platform position appears in the image: the camera fix.

The tracker measures the centre of the box around the dish's outline. That is not
the image of the robot's centre: seen from above, the side of a bowl away from the
optical axis shows its wall, which is nearer the camera and so magnified (a tall
bowl at the arena's edge under a low camera shifts its box by ~10 mm), and a
tilted dish leans its wall over. So the fix inverts a model of the outline: the
dish as the catalog describes it (rim diameter, height, foot diameter; an
elliptic wall from the vertical rim to the flat foot, the shape the simulator
renders; a real dish's wall differs, which biases the fix by a fraction of that),
its rim pivot at a known height over the robot, tilted by the platform, seen by
the pinhole camera at the guide's height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import Dish

RINGS = 10
AZIMUTHS = 72


@dataclass(frozen=True)
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float


def _tilt_matrix(tilt_deg: float, direction_deg: float) -> np.ndarray:
    """Rotation taking up to n = sin τ·d(φ) + cos τ·z (platform frame, y down,
    directions counter-clockwise as seen from the camera)."""
    tau = math.radians(tilt_deg)
    if abs(tau) < 1e-9:
        return np.eye(3)
    a = math.radians(direction_deg)
    d = np.array([math.cos(a), -math.sin(a), 0.0])
    k = np.cross([0.0, 0.0, 1.0], d)
    k /= np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(tau) * kx + (1 - math.cos(tau)) * (kx @ kx)


class Silhouette:
    """The dish's outline points in its own frame, and their box in the image."""

    def __init__(self, dish: Dish, rim_z_mm: float) -> None:
        big_r = dish.diameter_mm / 2
        top_r = dish.top_diameter_mm / 2
        u = np.linspace(0.0, 1.0, RINGS)
        r = top_r + (big_r - top_r) * np.sqrt(np.clip(1 - u * u, 0, 1))
        z = dish.height_mm * u
        a = np.linspace(0, 2 * math.pi, AZIMUTHS, endpoint=False)
        self.points = np.stack(
            [
                (r[:, None] * np.cos(a)[None]).ravel(),
                (-r[:, None] * np.sin(a)[None]).ravel(),
                np.repeat(z, a.size),
            ],
            axis=1,
        )
        self.rim_z_mm = rim_z_mm
        self.radius_mm = big_r

    def box_px(
        self,
        x_mm: float,
        y_mm: float,
        camera_height_mm: float,
        cam: Camera,
        tilt_deg: float = 0.0,
        tilt_direction_deg: float = 0.0,
    ) -> tuple[float, float, float, float]:
        """x0, y0, x1, y1 of the outline's box in the image."""
        pts = self.points @ _tilt_matrix(tilt_deg, tilt_direction_deg).T
        pts = pts + np.array([x_mm, y_mm, self.rim_z_mm])
        depth = camera_height_mm - pts[:, 2]
        u = cam.cx + cam.fx * pts[:, 0] / depth
        v = cam.cy + cam.fy * pts[:, 1] / depth
        return float(u.min()), float(v.min()), float(u.max()), float(v.max())

    def box_centre_px(
        self,
        x_mm: float,
        y_mm: float,
        camera_height_mm: float,
        cam: Camera,
        tilt_deg: float = 0.0,
        tilt_direction_deg: float = 0.0,
    ) -> tuple[float, float]:
        b = self.box_px(x_mm, y_mm, camera_height_mm, cam, tilt_deg, tilt_direction_deg)
        return ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)

    def rim_radius_px(self, camera_height_mm: float, cam: Camera) -> float:
        return self.radius_mm * cam.fx / (camera_height_mm - self.rim_z_mm)

    def locate(
        self,
        centre_px: tuple[float, float],
        camera_height_mm: float,
        cam: Camera,
        tilt_deg: float = 0.0,
        tilt_direction_deg: float = 0.0,
        iterations: int = 4,
    ) -> tuple[float, float]:
        """The platform position whose outline's box is centred at `centre_px`
        (fixed-point iteration; the model is nearly a scaling, so it converges fast)."""
        depth = camera_height_mm - self.rim_z_mm
        sx, sy = depth / cam.fx, depth / cam.fy
        x = (centre_px[0] - cam.cx) * sx
        y = (centre_px[1] - cam.cy) * sy
        for _ in range(iterations):
            u, v = self.box_centre_px(x, y, camera_height_mm, cam, tilt_deg, tilt_direction_deg)
            x += (centre_px[0] - u) * sx
            y += (centre_px[1] - v) * sy
        return x, y
