"""Small UV crops of real-photo surfaces, with or without a marker, for property tests.

A crop is the photograph (a dish texture or a background) lit by the UV cast as a
reflectance, a marker blended in at a sub-pixel position with a chosen contrast along
the ink's colour direction, then glare, haze, gain/offset, noise and JPEG. It is built
in float and quantised once, as a camera would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .photos import background, dish_texture

CAST_RGB = (70, 20, 110)
SURFACES = ("cup", "red", "dark-red", "brass", "wood", "gravel", "felt", "black", "rack", "clutter")


@dataclass(frozen=True)
class Crop:
    surface: str = "cup"
    size: int = 80
    pick: int = 0  # which part of the photograph (0..)
    ink_rgb: tuple[int, int, int] = (90, 255, 120)
    marker: bool = True
    x: float = 40.0
    y: float = 40.0
    radius: float = 2.5  # px; the marker is 2 radius across
    contrast: float = 0.0  # along the ink's direction, in units of the surround's noise
    halo: bool = False
    tape: bool = False  # hidden ink: grey tape over it, no glow
    noise: float = 0.0
    glare: float = 0.0  # grey level added at a spot's centre (clipped at 255)
    haze: float = 0.0
    jpeg: int = 0  # 0: no JPEG


def base(c: Crop) -> np.ndarray:
    """The surface under UV, float BGR, before any marker."""
    rng = np.random.default_rng(c.pick)
    if c.surface in ("felt", "black", "rack", "clutter"):
        big = background(c.surface, 640, 360, rng).astype(np.float32)
        x0 = int(rng.integers(0, 640 - c.size))
        y0 = int(rng.integers(20, 340 - c.size))
        img = big[y0 : y0 + c.size, x0 : x0 + c.size]
    else:
        tex = dish_texture(c.surface, 3 * c.size).astype(np.float32)
        o = int(rng.integers(c.size // 2, c.size))
        img = tex[o : o + c.size, o : o + c.size]
    cast = np.array(CAST_RGB[::-1], np.float32) / 255.0 * 1.3
    return np.ascontiguousarray(img * cast)


def direction_bgr(ink_rgb: tuple[int, int, int]) -> np.ndarray:
    """The ink's chroma direction, as the detector's colour model defines it (unit, zero
    sum, the cast's component along it removed)."""
    d = np.array(ink_rgb, np.float64) - np.mean(ink_rgb)
    d /= np.linalg.norm(d)
    cast = np.array(CAST_RGB, np.float64) - np.mean(CAST_RGB)
    cast /= np.linalg.norm(cast)
    if d @ cast > 0:
        d = d - (d @ cast) * cast
        d /= np.linalg.norm(d)
    return d[::-1]


def surround_noise(img: np.ndarray, c: Crop) -> float:
    """The score's spread over the marker's surround (2 to 4 diameters from it): the
    issue's 'local noise', measured on the crop without the marker."""
    s = img @ direction_bgr(c.ink_rgb)
    yy, xx = np.mgrid[0 : c.size, 0 : c.size]
    d = np.hypot(xx - c.x, yy - c.y)
    ring = (d >= 4 * c.radius) & (d <= 8 * c.radius)
    return float(s[ring].std())


def render_float(c: Crop) -> tuple[np.ndarray, float]:
    """The light reaching the sensor (float BGR, unclipped) and the marker's contrast
    in score units (0 without a marker)."""
    img = base(c)
    yy, xx = np.mgrid[0 : c.size, 0 : c.size].astype(np.float32)
    d = np.hypot(xx - c.x, yy - c.y)
    contrast = 0.0
    if c.tape:
        t = ((np.abs(xx - c.x) <= 1.6 * c.radius) & (np.abs(yy - c.y) <= 1.6 * c.radius))[..., None]
        tape = np.array([170, 175, 175], np.float32) * np.array(CAST_RGB[::-1]) / 255 * 1.3
        img = np.where(t, tape, img).astype(np.float32)
    elif c.marker and c.contrast > 0:
        # the noise the marker must beat: the surround's, with the sensor noise added
        sigma = math.hypot(surround_noise(img, c), c.noise)
        want = c.contrast * max(sigma, 1.0)
        g = np.clip(c.radius + 0.5 - d, 0, 1)
        if c.halo:
            g = np.maximum(g, 0.3 * np.exp(-0.5 * (d / (2 * c.radius)) ** 2))
        u = direction_bgr(c.ink_rgb)
        ink = np.array(c.ink_rgb[::-1], np.float32)
        # blend towards the ink with the glow strength that gives the centre `want`
        local = img[int(round(c.y)), int(round(c.x))]
        step = float((ink - local) @ u)
        a = min(1.0, want / max(step, 1e-6))
        contrast = a * step
        img = img * (1 - a * g[..., None]) + a * g[..., None] * ink
    if c.glare > 0:
        gx, gy = c.size * 0.3, c.size * 0.7
        img = img + c.glare * np.exp(-0.5 * ((xx - gx) ** 2 + (yy - gy) ** 2) / 12.0**2)[..., None]
        img = np.clip(img, 0, 255)
    if c.haze > 0:
        img = img * (1 - c.haze) + c.haze * 200
    if c.noise > 0:
        img = img + np.random.default_rng(c.pick + 1).normal(0, c.noise, img.shape)
    return img, contrast


def render(c: Crop, gain: float = 1.0, offset: float = 0.0) -> tuple[np.ndarray, float]:
    """The crop as the camera gives it (uint8 BGR, after a global gain and offset and
    JPEG), and the marker's contrast in score units at gain 1 (0 without a marker)."""
    img, contrast = render_float(c)
    out = np.clip(np.round(img * gain + offset), 0, 255).astype(np.uint8)
    if c.jpeg:
        _, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, c.jpeg])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out, contrast
