"""Synthetic frames for unit tests: drawn with exact sub-pixel geometry (8x
supersampling), then the rig's nuisances: violet cast, noise, glare, fog, blur, JPEG."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

SS = 8  # supersampling
CAST_BGR = (110, 20, 70)
INK_BGR = (120, 255, 90)


def _disc_mask(h: int, w: int, discs: Sequence[tuple[float, float, float]]) -> np.ndarray:
    """Coverage in [0, 1] of discs (x, y, r) in pixel coordinates (pixel centres at integers)."""
    big = np.zeros((h * SS, w * SS), np.uint8)
    for x, y, r in discs:
        c = ((x + 0.5) * SS - 0.5, (y + 0.5) * SS - 0.5)
        cv2.circle(
            big,
            (int(round(c[0] * 16)), int(round(c[1] * 16))),
            int(round(r * SS * 16)),
            255,
            -1,
            cv2.LINE_AA,
            4,
        )
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def jpeg(img: np.ndarray, quality: int = 90) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def jpeg_bytes(img: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def add_noise(img: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    n = rng.normal(0, sigma, img.shape)
    return np.clip(img.astype(np.float32) + n, 0, 255).astype(np.uint8)


def add_glare(img: np.ndarray, spots: Sequence[tuple[float, float, float, float]]) -> np.ndarray:
    """Near-white Gaussian spots (x, y, sigma, strength 0..1) added to every channel."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    add = np.zeros((h, w), np.float32)
    for x, y, s, a in spots:
        add += a * 255 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * s * s))
    return np.clip(img.astype(np.float32) + add[..., None], 0, 255).astype(np.uint8)


def uv_frame(
    size: tuple[int, int],
    markers: Sequence[tuple[float, float, float]],
    *,
    dish: tuple[float, float, float] | None = None,
    ink_bgr: Sequence[float] = INK_BGR,
    cast_bgr: Sequence[float] = CAST_BGR,
    noise: float = 2.0,
    glare: Sequence[tuple[float, float, float, float]] = (),
    fog: float = 0.0,
    blur: tuple[float, float] = (0.0, 0.0),
    quality: int | None = 90,
    seed: int = 0,
) -> np.ndarray:
    """A UV frame: violet everywhere (brighter on the dish), ink discs (x, y, r) glowing."""
    w, h = size
    rng = np.random.default_rng(seed)
    cast = np.array(cast_bgr, np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = cast * 0.3
    if dish is not None:
        a = _disc_mask(h, w, [dish])[..., None]
        img = img * (1 - a) + a * cast * 0.75
    m = _disc_mask(h, w, markers)
    if blur != (0.0, 0.0):
        k = _line_kernel(*blur)
        m = cv2.filter2D(m, -1, k)
    img = img * (1 - m[..., None]) + m[..., None] * np.array(ink_bgr, np.float32)
    if fog > 0:
        img = img * (1 - fog) + fog * cast * 0.9
    out = np.clip(img, 0, 255).astype(np.uint8)
    if glare:
        out = add_glare(out, glare)
    if noise > 0:
        out = add_noise(out, noise, rng)
    return jpeg(out, quality) if quality else out


def _line_kernel(dx: float, dy: float) -> np.ndarray:
    n = int(math.ceil(max(abs(dx), abs(dy)))) * 2 + 3
    k = np.zeros((n * SS, n * SS), np.uint8)
    c = (n * SS - 1) / 2
    p0 = (c - dx * SS / 2, c - dy * SS / 2)
    p1 = (c + dx * SS / 2, c + dy * SS / 2)
    cv2.line(k, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), 255, SS, cv2.LINE_AA)
    k = cv2.resize(k, (n, n), interpolation=cv2.INTER_AREA).astype(np.float32)
    return k / k.sum()


def white_frame(
    size: tuple[int, int],
    dish: tuple[float, float, float] | None,
    *,
    background_bgr: Sequence[float] = (40, 140, 55),
    dish_bgr: Sequence[float] = (232, 238, 240),
    rails: bool = False,
    noise: float = 2.0,
    quality: int | None = 90,
    seed: int = 0,
) -> np.ndarray:
    """A white-light frame: a shaded disc (dish) on a background, optional grey rails."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.float32)
    img[:] = background_bgr
    if rails:
        img[:, : w // 10] = (170, 172, 175)
        img[: h // 12, :] = (170, 172, 175)
    if dish is not None:
        cx, cy, r = dish
        a = _disc_mask(h, w, [dish])
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        d = np.clip(np.hypot(xx - cx, yy - cy) / max(r, 1e-6), 0, 1)
        shade = 0.45 + 0.55 * np.sqrt(
            np.clip(1 - d * d, 0, 1)
        )  # brighter on top, darker at the rim
        col = shade[..., None] * np.array(dish_bgr, np.float32)
        img = img * (1 - a[..., None]) + a[..., None] * col
    out = np.clip(img, 0, 255).astype(np.uint8)
    if noise > 0:
        out = add_noise(out, noise, rng)
    return jpeg(out, quality) if quality else out


def mixed_frame(top: np.ndarray, bottom: np.ndarray, split_row: int, ramp: int = 0) -> np.ndarray:
    """Rolling-shutter mix: rows above split_row from `top`, below from `bottom`."""
    h = top.shape[0]
    wgt = (
        np.clip((np.arange(h, dtype=np.float32) - split_row) / max(1, ramp) + 0.5, 0, 1)
        if ramp
        else (np.arange(h) >= split_row).astype(np.float32)
    )
    wgt = wgt[:, None, None]
    return np.clip(top * (1 - wgt) + bottom * wgt, 0, 255).astype(np.uint8)


def nine_layout(
    centre: tuple[float, float],
    rim_r: float,
    pick_r: float,
    yaw_deg: float,
    *,
    tilt: tuple[float, float] = (0.0, 0.0),
    top_offset: tuple[float, float] = (0.0, 0.0),
) -> list[tuple[float, float]]:
    """The nine keypoints in image pixels: rim ring (kp0-3), pick ring (kp4-7), grasp (kp8).
    Counter-clockwise as seen in the image (y down); kp0 and kp4 at the same azimuth.
    tilt = (amount 0..0.3, direction deg): an affine squash along that direction;
    top_offset: shift of the top (pick ring, grasp) against the rim (tilt/parallax)."""
    cx, cy = centre
    amt, tdir = tilt
    t = math.radians(tdir)
    u = np.array([math.cos(t), -math.sin(t)])
    squash = np.eye(2) - amt * np.outer(u, u)

    def ring(r: float, c: tuple[float, float]) -> list[tuple[float, float]]:
        out = []
        for k in range(4):
            a = math.radians(yaw_deg + 90 * k)
            v = squash @ np.array([r * math.cos(a), -r * math.sin(a)])
            out.append((c[0] + float(v[0]), c[1] + float(v[1])))
        return out

    top = (cx + top_offset[0], cy + top_offset[1])
    return ring(rim_r, (cx, cy)) + ring(pick_r, top) + [top]
