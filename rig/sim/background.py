"""Platform textures as albedo images in platform millimetres: green cloth,
black felt, a dishwasher rack; guard rails at the arena edge; a dark surround."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rig.config import ArenaConfig
from rig.devices import Light
from rig.sim.geometry import Pinhole
from rig.sim.shading import DARK_GAIN

WHITE_GAIN = 0.92
UV_BACKGROUND_GAIN = 0.55


def make_texture(
    kind: str,
    arena: ArenaConfig,
    extent_mm: tuple[float, float],
    px_per_mm: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """BGR uint8 albedo covering extent_mm (w, h) centred on the optical axis.

    Only the arena is computed in float (then clipped and truncated); the bench
    around it and the rails are whole grey levels, written as uint8 directly."""
    w = int(round(extent_mm[0] * px_per_mm)) | 1
    h = int(round(extent_mm[1] * px_per_mm)) | 1
    # surround: a dark grey bench
    tex = np.empty((h, w, 3), np.uint8)
    tex[:] = (48, 50, 52)
    ax0 = int(round((w - 1) / 2 - arena.width_mm / 2 * px_per_mm))
    ax1 = int(round((w - 1) / 2 + arena.width_mm / 2 * px_per_mm))
    ay0 = int(round((h - 1) / 2 - arena.depth_mm / 2 * px_per_mm))
    ay1 = int(round((h - 1) / 2 + arena.depth_mm / 2 * px_per_mm))
    aw, ah = ax1 - ax0, ay1 - ay0
    # low-frequency unevenness so the background is not a flat colour
    lf = cv2.resize(
        rng.normal(0, 1, (max(2, ah // 40), max(2, aw // 40))).astype(np.float32), (aw, ah)
    )
    hf: np.ndarray = cv2.GaussianBlur(rng.normal(0, 1, (ah, aw)).astype(np.float32), (0, 0), 1.2)
    if kind == "green":
        base = np.array([60, 150, 40], np.float32)  # BGR chroma-key cloth
        area = base + (lf * 6 + hf * 10)[..., None]
    elif kind == "black":
        base = np.array([22, 22, 24], np.float32)
        area = base + (lf * 2 + hf * 4)[..., None]
    else:  # dishwasher rack: dark tray under a grid of grey-blue plastic bars
        area = np.empty((ah, aw, 3), np.float32)
        area[:] = (35, 35, 38)
        area += (lf * 3 + hf * 4)[..., None]
        pitch = 26.0 * px_per_mm
        bar = max(1, int(round(5.0 * px_per_mm)))
        bar_colour = np.array([150, 135, 120], np.float32)
        for x in np.arange(pitch / 2, aw, pitch):
            x0 = int(round(x - bar / 2))
            area[:, max(0, x0) : x0 + bar] = bar_colour
        for y in np.arange(pitch / 2, ah, pitch):
            y0 = int(round(y - bar / 2))
            area[max(0, y0) : y0 + bar, :] = bar_colour * 0.92
        area += (hf * 5)[..., None]
    tex[ay0:ay1, ax0:ax1] = np.clip(area, 0, 255).astype(np.uint8)
    # guard rails: brushed aluminium strips on the edge, inside the arena
    g = max(1, int(round(arena.guard_mm * px_per_mm)))
    rail = (170, 172, 175)
    for sl in (
        (slice(ay0, ay1), slice(ax0, ax0 + g)),
        (slice(ay0, ay1), slice(ax1 - g, ax1)),
        (slice(ay0, ay0 + g), slice(ax0, ax1)),
        (slice(ay1 - g, ay1), slice(ax0, ax1)),
    ):
        tex[sl] = rail
    return tex


class Pyramid:
    """Gaussian pyramid of a texture, each level made the first time it is asked for
    (most sweeps use one or two of them)."""

    def __init__(self, base: np.ndarray, levels: int = 4) -> None:
        self._levels = [base]
        h, w = base.shape[:2]
        self.count = 1
        while self.count <= levels and min(h, w) >= 64:
            h, w = (h + 1) // 2, (w + 1) // 2
            self.count += 1

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, level: int) -> np.ndarray:
        while len(self._levels) <= level:
            self._levels.append(cv2.pyrDown(self._levels[-1]))
        return self._levels[level]


class Platform:
    """The platform's albedo as the camera sees it under each light, at any height."""

    def __init__(
        self, albedo: np.ndarray, uv_cast_bgr: np.ndarray, px_per_mm: float, cam: Pinhole
    ) -> None:
        self.albedo = albedo
        self.cast = uv_cast_bgr
        self.px_per_mm = px_per_mm
        self.cam = cam
        self.size = (albedo.shape[1], albedo.shape[0])
        self._lit: dict[Light, Pyramid] = {}

    def lit(self, light: Light) -> Pyramid:
        """The platform as lit by `light`, made on first use. Each is a function of the
        albedo's grey level (per channel), applied through a 256-entry table computed
        with the same float32 arithmetic as on the whole image."""
        tex = self._lit.get(light)
        if tex is None:
            levels = np.arange(256, dtype=np.float32)
            if light is Light.UV:
                grey = levels / 255.0
                uv = (0.35 + 0.65 * grey)[..., None] * self.cast * UV_BACKGROUND_GAIN
                lut = np.clip(uv, 0, 255).astype(np.uint8).reshape(256, 1, 3)
                g = cv2.cvtColor(self.albedo, cv2.COLOR_BGR2GRAY)
                img = cv2.LUT(cv2.merge([g, g, g]), lut)
            else:
                gain = WHITE_GAIN if light is Light.WHITE else DARK_GAIN
                img = cv2.LUT(self.albedo, (levels * gain).astype(np.uint8))
            tex = self._lit[light] = Pyramid(img)
        return tex

    def view(self, light: Light, cam_h: float) -> np.ndarray:
        """The camera's frame of the bare platform (a new uint8 image)."""
        cam = self.cam
        s = self.px_per_mm * cam_h / cam.fx
        pyr = self.lit(light)
        level = max(0, min(len(pyr) - 1, int(math.floor(math.log2(max(s, 1.0))))))
        tex = pyr[level]
        k = 2.0**level
        a = s / k
        ax = (-cam.cx * s + (self.size[0] - 1) / 2) / k
        ay = (-cam.cy * s * cam.fx / cam.fy + (self.size[1] - 1) / 2) / k
        m = np.array([[a, 0, ax], [0, a * cam.fx / cam.fy, ay]], np.float32)
        return cv2.warpAffine(
            tex,
            m,
            (cam.width, cam.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
