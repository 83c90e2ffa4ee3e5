"""A user's own dish from a photograph: the catalog's `texture` is a top-down photo of
the dish as it sits upside down on the robot (what the rig's camera sees), cropped
to the dish, whose rim touches the photo's inscribed circle. The renderer maps it
onto the dish's surface by each pixel's position in the dish's own frame, so it
turns, tilts and is shaded with the dish; it is the albedo under white light and
scales the violet cast under UV. The ink is not part of the photo: it is drawn
(under UV only) as for any dish.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.sim.shading import CropGeometry, DishPixels, ring_lut


@dataclass(frozen=True)
class DishPhoto:
    levels: list[np.ndarray]  # float32 BGR 0..255, each half the size of the one before
    reflect: list[np.ndarray]  # float32 UV reflectance 0.35..1 from the photo's grey

    @staticmethod
    def load(path: str) -> DishPhoto:
        img = cv2.imread(path, cv2.IMREAD_COLOR)
        if img is None:  # the catalog checked it; it changed since
            raise ValueError(f"dish photo {path} cannot be read")
        h, w = img.shape[:2]
        side = min(h, w)  # the dish is the inscribed circle of a centred square
        img = img[
            (h - side) // 2 : (h - side) // 2 + side, (w - side) // 2 : (w - side) // 2 + side
        ]
        levels = [img]
        while levels[-1].shape[0] >= 32:
            levels.append(cv2.pyrDown(levels[-1]))
        bgr = [lv.astype(np.float32) for lv in levels]
        reflect = [
            0.35 + 0.65 * cv2.cvtColor(lv, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
            for lv in levels
        ]
        return DishPhoto(bgr, reflect)

    def albedo(
        self, px: DishPixels, geo: CropGeometry, rim_radius_mm: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel BGR albedo (float32, h×w×3) and UV reflectance (h×w) of px.

        A pixel at image offset (du, dv) from its ring's centre lies, in the world,
        (du·z/fx, dv·z/fy) from it (z: that centre's depth); the dish's rotation's
        horizontal block takes that back to the dish frame, where the photo is laid."""
        assert geo.centres_depth is not None and geo.fy > 0
        ch, cw = px.idx.shape
        depth = cv2.LUT(px.idx, ring_lut(geo.centres_depth))
        du = (np.arange(cw, dtype=np.float32) + px.x0)[None, :] - cv2.LUT(
            px.idx, ring_lut(geo.centres_px[:, 0])
        )
        dv = (np.arange(ch, dtype=np.float32) + px.y0)[:, None] - cv2.LUT(
            px.idx, ring_lut(geo.centres_px[:, 1])
        )
        wx = du * depth / geo.fx
        wy = dv * depth / geo.fy
        inv = np.linalg.inv(geo.rot[:2, :2]).astype(np.float32)
        # the level whose rim radius is closest above the dish's size in this frame
        rim_px = geo.fx * rim_radius_mm / float(geo.centres_depth[0])
        full = self.levels[0].shape[0] / 2
        level = max(0, min(len(self.levels) - 1, int(math.floor(math.log2(full / rim_px)))))
        tex, refl = self.levels[level], self.reflect[level]
        r_tex = tex.shape[0] / 2
        k = np.float32(r_tex / rim_radius_mm)
        c = np.float32(r_tex - 0.5)
        map_x = (inv[0, 0] * wx + inv[0, 1] * wy) * k + c
        map_y = (inv[1, 0] * wx + inv[1, 1] * wy) * k + c
        flags, border = cv2.INTER_LINEAR, cv2.BORDER_REPLICATE
        albedo = cv2.remap(tex, map_x, map_y, flags, borderMode=border)
        reflect = cv2.remap(refl, map_x, map_y, flags, borderMode=border)
        return albedo, reflect
