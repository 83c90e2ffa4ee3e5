"""Whole-frame effects of the simulated camera: steam (fog), glare spots and
sensor noise. Each is built once from the scene's random generator (in the order
the renderer draws them) and applied per frame."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rig.devices import Light
from rig.sim.parallel import RowSplit


class SensorNoise:
    """Three pre-drawn Gaussian noise fields, shifted per frame by a seeded offset.

    Adding a signed noise field with saturation is split into a saturating add of its
    positive part and a saturating subtract of its negative part: a pixel's noise is
    one or the other, so the result is exactly uint8(clip(image + noise)) without
    widening the frame to int16."""

    def __init__(self, rng: np.random.Generator, sigma: float, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.pos: list[np.ndarray] = []
        self.neg: list[np.ndarray] = []
        for _ in range(3):
            # max(trunc(clip(n, -127, 127)), 0) is trunc(clip(n, 0, 127)), and its
            # negative part trunc(clip(-n, 0, 127)): the same bytes without an int16 field
            n = rng.normal(0, sigma, (height + 16, width + 16, 3))
            self.pos.append(np.clip(n, 0, 127).astype(np.uint8))
            np.negative(n, out=n)
            self.neg.append(np.clip(n, 0, 127, out=n).astype(np.uint8))

    def apply(self, img: np.ndarray, seed: int, frame_index: int, split: RowSplit) -> np.ndarray:
        """Adds the frame's noise to img in place (img must be a uint8 frame we own)."""
        k = frame_index % len(self.pos)
        oy, ox = np.random.default_rng((seed, frame_index)).integers(0, 16, 2)
        pos, neg, w = self.pos[k], self.neg[k], self.width

        def rows(r0: int, r1: int) -> None:
            band = img[r0:r1]
            cv2.add(band, pos[oy + r0 : oy + r1, ox : ox + w], dst=band)
            cv2.subtract(band, neg[oy + r0 : oy + r1, ox : ox + w], dst=band)

        split.run(self.height, rows)
        return img


class Fog:
    """Slowly drifting steam: a smooth field blending the frame towards a haze colour."""

    def __init__(
        self,
        rng: np.random.Generator,
        amount: float,
        uv_cast_rgb: tuple[int, int, int],
        width: int,
        height: int,
    ) -> None:
        f: np.ndarray = cv2.GaussianBlur(
            rng.random((max(2, height // 48) + 8, max(2, width // 48) + 8)).astype(np.float32),
            (0, 0),
            1.5,
        )
        self.field = (f - f.min()) / max(1e-6, float(f.max() - f.min()))
        self.amount = amount
        self.uv_cast_rgb = uv_cast_rgb
        self.size = (width, height)
        self._colour: dict[Light, np.ndarray] = {}

    def apply(self, img: np.ndarray, light: Light, t: float) -> np.ndarray:
        f = self.field
        # drift the steam slowly across the view
        sx = int(t * 0.6) % 8
        sy = int(t * 0.35) % 8
        field = f[sy : sy + f.shape[0] - 8, sx : sx + f.shape[1] - 8]
        field = cv2.resize(field, self.size, interpolation=cv2.INTER_CUBIC)
        amount = np.clip(field * (self.amount * 0.85), 0, 0.95)
        colour = self._colour.get(light)
        if colour is None:
            bgr = {
                Light.WHITE: (205, 205, 200),
                Light.UV: tuple(int(c * 0.9) for c in self.uv_cast_rgb[::-1]),
                Light.OFF: (6, 6, 6),
            }[light]
            colour = np.empty_like(img)
            colour[:] = bgr
            self._colour[light] = colour
        return cv2.blendLinear(img, colour, 1.0 - amount, amount)


class Glare:
    """Bright reflections of lamps wandering slowly over the view."""

    def __init__(self, rng: np.random.Generator, spots: int, width: int, height: int) -> None:
        w, h = width, height
        self.spots = [
            (
                rng.uniform(0.1, 0.9) * w,
                rng.uniform(0.1, 0.9) * h,
                rng.uniform(0.04, 0.1) * w,
                rng.uniform(0.55, 0.95),
                rng.uniform(0, 2 * math.pi),
                rng.uniform(0.05, 0.2),
            )
            for _ in range(spots)
        ]
        self._sprites: dict[int, np.ndarray] = {}

    def _sprite(self, i: int) -> np.ndarray:
        sprite = self._sprites.get(i)
        if sprite is None:
            _, _, rad, strength, _, _ = self.spots[i]
            r = int(math.ceil(3 * rad))
            yy, xx = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float32)
            blob = strength * 255 * np.exp(-(xx**2 + yy**2) / (2 * rad * rad))
            sprite = np.repeat(blob[..., None], 3, axis=2).astype(np.uint8)
            self._sprites[i] = sprite
        return sprite

    def apply(self, img: np.ndarray, t: float) -> np.ndarray:
        """Adds the spots in place (img must be a uint8 frame we own)."""
        h, w = img.shape[:2]
        for i, (gx, gy, _, _, ph, om) in enumerate(self.spots):
            sprite = self._sprite(i)
            r = sprite.shape[0] // 2
            cx = int(round(gx + 0.08 * w * math.sin(om * t + ph)))
            cy = int(round(gy + 0.06 * h * math.cos(0.7 * om * t + ph)))
            x0, x1 = max(0, cx - r), min(w, cx + r + 1)
            y0, y1 = max(0, cy - r), min(h, cy + r + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            roi = img[y0:y1, x0:x1]
            cv2.add(roi, sprite[y0 - cy + r : y1 - cy + r, x0 - cx + r : x1 - cx + r], dst=roi)
        return img
