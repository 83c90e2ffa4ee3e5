"""Frames of a photo-based rig: a real-photo dish moving over a real-photo platform.

Independent of rig.sim: nothing here imports rig. The light model is the plain one
of a camera over a lit scene:

* white frame: the photographs as they are (the dish pasted with an anti-aliased
  silhouette, foreshortened by its tilt);
* UV frame: the same scene times the UV LEDs' violet cast as a reflectance
  (``uv = white * cast / 255 * uv_gain``), so every surface keeps its texture and
  shading; the ink glows in its own colour over it (with an optional halo of
  scattered glow around it); hidden ink is under grey tape, seen in both lights;
* then, in this order: glare spots (grey added, clipped), haze (a veil towards
  light grey), a global gain and offset, Gaussian sensor noise, JPEG.

Motion blur integrates the dish over the exposure; a rolling-shutter mixed frame
takes its rows from the two lights on either side of a switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from .photos import background, dish_texture


@dataclass(frozen=True)
class Scene:
    width: int = 1280
    height: int = 720
    dish: str = "cup"  # photos.DISHES
    background: str = "felt"  # photos.BACKGROUNDS
    dish_diameter_mm: float = 90.0
    fx: float = 900.0  # pixels, at width 1280 (scaled with the width)
    camera_height_mm: float = 700.0
    ink_rgb: tuple[int, int, int] = (90, 255, 120)
    cast_rgb: tuple[int, int, int] = (70, 20, 110)
    uv_gain: float = 1.3
    ink_glow: float = 1.0  # 1 = full glow of ink_rgb
    marker_radius_mm: float = 3.0
    halo: bool = False
    noise_sigma: float = 1.0
    jpeg_quality: int = 90
    glare_spots: int = 0
    haze: float = 0.0  # 0..1 veil
    gain: float = 1.0
    offset: float = 0.0
    motion_blur: bool = False
    speed_px_per_frame: float = 2.0
    mixed_fraction: float = 0.0
    hidden_fraction: float = 0.0
    tilt_deg: float = 0.0
    fps: float = 30.0
    seed: int = 0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def fx_px(self) -> float:
        return self.fx * self.width / 1280.0

    @property
    def px_per_mm(self) -> float:
        return self.fx_px / self.camera_height_mm

    @property
    def dish_radius_px(self) -> float:
        return self.dish_diameter_mm / 2 * self.px_per_mm

    @property
    def marker_radius_px(self) -> float:
        return self.marker_radius_mm * self.px_per_mm


@dataclass
class Frame:
    seq: int
    t: float
    light: str  # what the schedule says: white | uv
    true_light: str  # white | uv | mixed
    image: np.ndarray  # BGR uint8, before JPEG
    truth: dict[str, Any]


class PhotoRig:
    """Renders frame `seq` of a scene: white on even frames, UV on odd ones."""

    def __init__(self, scene: Scene) -> None:
        self.s = scene
        rng = np.random.default_rng(scene.seed)
        self.rng = rng
        self.bg = background(scene.background, scene.width, scene.height, rng).astype(np.float32)
        R = scene.dish_radius_px
        self.R = R
        side = int(math.ceil(2 * R)) + 4
        self.tex = cv2.resize(
            dish_texture(scene.dish, 512), (side, side), interpolation=cv2.INTER_AREA
        ).astype(np.float32)
        c = (side - 1) / 2
        yy, xx = np.mgrid[0:side, 0:side].astype(np.float32)
        self.alpha = np.clip(R + 0.5 - np.hypot(xx - c, yy - c), 0, 1).astype(np.float32)
        self.c = c
        self.side = side
        # the marker sits off-centre on the dish, where a grasp point would be
        a = rng.uniform(0, 2 * math.pi)
        self.marker_off = (0.25 * R * math.cos(a), 0.25 * R * math.sin(a))
        self.tilt_dir = rng.uniform(0, math.pi)
        self.phase = rng.uniform(0, 2 * math.pi, 2)
        self.glare = [
            (
                rng.uniform(0, scene.width),
                rng.uniform(0, scene.height),
                rng.uniform(6, 30),
                rng.uniform(120, 220),
            )
            for _ in range(scene.glare_spots)
        ]
        self._glare: np.ndarray | None = None
        n = 100000
        self.hidden_blocks = rng.random(n // 30 + 1) < scene.hidden_fraction
        self.mixed = rng.random(n) < scene.mixed_fraction

    # --- geometry ----------------------------------------------------------------------

    def _affine(self) -> np.ndarray:
        """2x2: the dish's top view as seen with its tilt (foreshortened along tilt_dir)."""
        th, ph = math.radians(self.s.tilt_deg), self.tilt_dir
        rot = np.array([[math.cos(ph), -math.sin(ph)], [math.sin(ph), math.cos(ph)]])
        return rot @ np.diag([math.cos(th), 1.0]) @ rot.T

    def centre(self, t: float) -> tuple[float, float]:
        s = self.s
        m = self.R + max(4, s.height // 24) + 6
        ax, ay = max(0.0, s.width / 2 - m), max(0.0, s.height / 2 - m)
        # a Lissajous path whose peak speed is speed_px_per_frame
        w = s.speed_px_per_frame * s.fps / max(1.0, math.hypot(ax, 1.3 * ay))
        return (
            s.width / 2 + ax * math.sin(w * t + self.phase[0]),
            s.height / 2 + ay * math.sin(1.3 * w * t + self.phase[1]),
        )

    def marker_at(self, t: float) -> tuple[float, float]:
        cx, cy = self.centre(t)
        A = self._affine()
        ox, oy = A @ np.array(self.marker_off)
        return (cx + float(ox), cy + float(oy))

    def box_at(self, t: float) -> list[float]:
        cx, cy = self.centre(t)
        A = self._affine()
        R = self.R
        hx, hy = R * math.hypot(A[0, 0], A[0, 1]), R * math.hypot(A[1, 0], A[1, 1])
        x0, y0 = max(0.0, cx - hx), max(0.0, cy - hy)
        x1, y1 = min(float(self.s.width), cx + hx), min(float(self.s.height), cy + hy)
        # edges: pixel centres are integers, so the image spans -0.5 .. W - 0.5
        return [x0, y0, x1, y1]

    # --- rendering ---------------------------------------------------------------------

    def hidden(self, seq: int) -> bool:
        return bool(self.hidden_blocks[(seq // 30) % self.hidden_blocks.size])

    def _scene(self, t0: float, light: str, hidden: bool) -> np.ndarray:
        s = self.s
        img = self.bg.copy()
        exp = 1.0 / s.fps
        times = [t0 + exp * (k + 0.5) / 7 for k in range(7)] if s.motion_blur else [t0 + exp / 2]
        A = self._affine()
        acc = np.zeros_like(img)
        acc_a = np.zeros(img.shape[:2], np.float32)
        glow = np.zeros(img.shape[:2], np.float32)
        rm = s.marker_radius_px
        for t in times:
            cx, cy = self.centre(t)
            M = np.zeros((2, 3))
            M[:, :2] = A
            M[:, 2] = np.array([cx, cy]) - A @ np.array([self.c, self.c])
            lay = cv2.warpAffine(self.tex, M, (s.width, s.height), flags=cv2.INTER_LINEAR)
            al = cv2.warpAffine(self.alpha, M, (s.width, s.height), flags=cv2.INTER_LINEAR)
            acc += lay * al[..., None]
            acc_a += al
            mx, my = self.marker_at(t)
            # the marker's neighbourhood only (halo: 2 rm sigma, negligible beyond 8 rm)
            k = int(math.ceil(8 * rm)) + 2
            x0, y0 = max(0, int(mx) - k), max(0, int(my) - k)
            x1, y1 = min(s.width, int(mx) + k + 1), min(s.height, int(my) + k + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
            d = np.hypot(xx - mx, yy - my)
            if hidden:
                tape = (np.abs(xx - mx) <= 1.6 * rm) & (np.abs(yy - my) <= 1.6 * rm)
                glow[y0:y1, x0:x1] -= tape.astype(np.float32)  # negative marks the tape
            else:
                g = np.clip(rm + 0.5 - d, 0, 1)
                if s.halo:
                    g = np.maximum(g, 0.35 * np.exp(-0.5 * (d / (2.0 * rm)) ** 2))
                glow[y0:y1, x0:x1] += g
        n = len(times)
        acc_a /= n
        acc /= n
        glow /= n
        img = img * (1 - acc_a[..., None]) + acc
        if hidden:
            tape = np.clip(-glow, 0, 1)[..., None]
            img = img * (1 - tape) + tape * np.array([170, 175, 175], np.float32)
        if light == "uv":
            cast = np.array(s.cast_rgb[::-1], np.float32) / 255.0 * s.uv_gain
            img = img * cast
            if not hidden:
                g = np.clip(glow, 0, 1)[..., None] * s.ink_glow
                img = img * (1 - g) + g * np.array(s.ink_rgb[::-1], np.float32)
        return img

    def _nuisance(self, img: np.ndarray, seq: int) -> np.ndarray:
        s = self.s
        if self.glare:
            img = img + self._glare_field()
        img = np.clip(img, 0, 255)
        if s.haze > 0:
            img = img * (1 - s.haze) + s.haze * 200.0
        img = img * s.gain + s.offset
        if s.noise_sigma > 0:
            rng = np.random.default_rng((s.seed, seq))
            img = img + rng.normal(0, s.noise_sigma, img.shape).astype(np.float32)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    def _glare_field(self) -> np.ndarray:
        if self._glare is None:
            s = self.s
            yy, xx = np.mgrid[0 : s.height, 0 : s.width].astype(np.float32)
            field = np.zeros((s.height, s.width), np.float32)
            for gx, gy, gr, ga in self.glare:
                field += ga * np.exp(-0.5 * ((xx - gx) ** 2 + (yy - gy) ** 2) / gr**2)
            self._glare = field[..., None]
        return self._glare

    def frame(self, seq: int) -> Frame:
        s = self.s
        t = seq / s.fps
        light = "white" if seq % 2 == 0 else "uv"
        hidden = self.hidden(seq)
        img = self._scene(t, light, hidden)
        true_light = light
        if self.mixed[seq % self.mixed.size]:
            other = self._scene(t, "uv" if light == "white" else "white", hidden)
            split = int(self.rng.uniform(0.2, 0.8) * s.height)
            w = np.clip((np.arange(s.height, dtype=np.float32) - split) / 8.0, 0, 1)
            img = img * (1 - w[:, None, None]) + other * w[:, None, None]
            true_light = "mixed"
        img = self._nuisance(img, seq)
        tm = t + 0.5 / s.fps
        mx, my = self.marker_at(tm)
        inside = 0 <= mx <= s.width - 1 and 0 <= my <= s.height - 1
        visible = inside and not hidden
        truth = {
            "seq": seq,
            "light": true_light,
            "grasp_px": [mx, my] if visible else None,
            "keypoints_px": [[mx, my, 2 if visible else (1 if inside else 0)]],
            "box_px": self.box_at(tm),
            "dish_xy_mm": [
                (self.centre(tm)[0] - s.width / 2) / s.px_per_mm,
                (self.centre(tm)[1] - s.height / 2) / s.px_per_mm,
            ],
            "dish_yaw_deg": 0.0,
            "tilt_deg": s.tilt_deg,
            "tilt_direction_deg": math.degrees(self.tilt_dir),
            "camera_height_mm": s.camera_height_mm,
            "mm_per_px": 1.0 / s.px_per_mm,
        }
        return Frame(seq, t, light, true_light, img, truth)

    def encode(self, img: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(self.s.jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()
