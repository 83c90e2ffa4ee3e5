"""The dish's pixels inside its crop: which ring covers each pixel, its coverage,
its world-frame normal, and from those its colour under each light.

Everything here computes, pixel for pixel, the same floating-point operations in
the same order and precision as the plain formulas the renderer was specified with
(tests/sim/reference_render.py), so frames are byte-identical to it; the speed
comes from not repeating work (look-up tables instead of gathers, no index grids,
in-place arithmetic, only the lights a frame needs), never from cheaper formulas.
The white and dark shading are float64 and the UV shading float32 because that is
what the specification's NumPy promotion rules give.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from rig.sim.geometry import DishModel

SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices
_ONE = 1 << SHIFT
LIGHT_DIR = np.array([-0.3, -0.4, 1.0]) / np.linalg.norm([-0.3, -0.4, 1.0])
HALF = (LIGHT_DIR + np.array([0.0, 0.0, 1.0])) / np.linalg.norm(
    LIGHT_DIR + np.array([0.0, 0.0, 1.0])
)
DARK_GAIN = 0.03
SPECULAR = 255 * 0.35  # peak of the Blinn-Phong highlight, grey levels


@dataclass(frozen=True)
class CropGeometry:
    """One dish pose in image pixels: what the crop-level shading needs of a Projection."""

    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) inside the image
    rings_px: np.ndarray  # (rings, segments, 2)
    centres_px: np.ndarray  # (rings, 2)
    hull_px: np.ndarray  # (n, 2)
    foot_px: np.ndarray  # (2, segments, 2)
    rot: np.ndarray  # (3, 3) dish → world
    cam_h: float
    fx: float
    fy: float = 0.0
    centres_depth: np.ndarray | None = None  # (rings,) mm, for mapping a dish photo


@dataclass(frozen=True)
class DishPixels:
    """The rasterised dish in its crop (or a band of the crop's rows). idx: ring + 1
    per pixel (0 = off the dish); alpha8: anti-aliased coverage; mult: the darkened
    foot and pick rims."""

    x0: int
    y0: int
    idx: np.ndarray
    alpha8: np.ndarray
    alpha: np.ndarray
    mult: np.ndarray

    def rows(self, r0: int, r1: int) -> DishPixels:
        return DishPixels(
            self.x0,
            self.y0 + r0,
            self.idx[r0:r1],
            self.alpha8[r0:r1],
            self.alpha[r0:r1],
            self.mult[r0:r1],
        )


@dataclass(frozen=True)
class Surface:
    """World-frame unit normal components of each pixel (wx, wy only when a light
    needs them)."""

    px: DishPixels
    wx: np.ndarray | None
    wy: np.ndarray | None
    wz: np.ndarray


def to_fixed(p: np.ndarray, off: np.ndarray) -> np.ndarray:
    return np.round((p - off) * _ONE).astype(np.int32)


def ring_lut(values: np.ndarray) -> np.ndarray:
    """float32 table indexed by idx: idx 0 (off the dish) reads ring 0, idx k ring k-1."""
    lut = np.zeros(256, np.float32)
    v = values.astype(np.float32)
    lut[0] = v[0]
    lut[1 : 1 + v.size] = v
    return lut


def rasterise(geo: CropGeometry) -> DishPixels:
    x0, y0, x1, y1 = geo.bbox
    cw, ch = x1 - x0, y1 - y0
    off = np.array([x0, y0], np.float64)
    idx = np.zeros((ch, cw), np.uint8)
    rings = to_fixed(geo.rings_px, off)
    for k in range(rings.shape[0]):
        cv2.fillPoly(idx, [rings[k]], k + 1, cv2.LINE_8, SHIFT)
    alpha8 = np.zeros((ch, cw), np.uint8)
    cv2.fillConvexPoly(alpha8, to_fixed(geo.hull_px, off), 255, cv2.LINE_AA, SHIFT)
    # a covered pixel no ring reached reads ring 1: max(idx, alpha8 > 0), without masks
    cv2.max(idx, cv2.min(alpha8, 1), dst=idx)
    mult = np.ones((ch, cw), np.float32)
    foot = to_fixed(geo.foot_px, off)
    thick = max(1, int(round(1.2 * geo.fx / geo.cam_h)))
    cv2.polylines(mult, [foot[0], foot[1]], True, 0.82, thick, cv2.LINE_AA, SHIFT)
    return DishPixels(x0, y0, idx, alpha8, alpha8.astype(np.float32) / 255.0, mult)


def surface(px: DishPixels, geo: CropGeometry, model: DishModel, need_xy: bool) -> Surface:
    """Per-pixel normal from the ring and the azimuth around that ring's centre."""
    ch, cw = px.idx.shape
    xs = np.arange(cw, dtype=np.float32) + px.x0
    ys = np.arange(ch, dtype=np.float32) + px.y0
    du = xs[None, :] - cv2.LUT(px.idx, ring_lut(geo.centres_px[:, 0]))
    dv = ys[:, None] - cv2.LUT(px.idx, ring_lut(geo.centres_px[:, 1]))
    norm = du * du
    norm += dv * dv
    np.sqrt(norm, out=norm)
    norm += 1e-6
    c = cv2.LUT(px.idx, ring_lut(model.normal_c))
    nx = c * du
    nx /= norm
    ny = np.multiply(c, dv, out=c)
    ny /= norm
    nz = cv2.LUT(px.idx, ring_lut(model.normal_s))
    r = geo.rot.astype(np.float32)

    def world(row: int) -> np.ndarray:
        w = nx * r[row, 0]
        w += ny * r[row, 1]
        w += nz * r[row, 2]
        return w

    return Surface(px, world(0) if need_xy else None, world(1) if need_xy else None, world(2))


def _dot64(surf: Surface, d: np.ndarray) -> np.ndarray:
    """max(0, w·d) in float64 (d is a float64 vector, so NumPy promotes)."""
    assert surf.wx is not None and surf.wy is not None
    out = surf.wx * d[0]
    out += surf.wy * d[1]
    out += surf.wz * d[2]
    return np.maximum(out, 0, out=out)


def _lambert(surf: Surface) -> np.ndarray:
    """0.30 + 0.70 · max(0, n·l), float64."""
    lam = _dot64(surf, LIGHT_DIR)
    lam *= 0.70
    lam += 0.30
    return lam


Planes = list[np.ndarray]  # a colour as its B, G and R planes, one 2-D array each


def _by_channel(bgr: np.ndarray, plane: Callable[[np.ndarray], np.ndarray]) -> Planes:
    """plane(c) for each channel c of a BGR triple or per-pixel map. Per plane, since
    NumPy's broadcast against a last axis of 3 runs several times slower than the same
    arithmetic on contiguous planes; a grey triple gives one plane three times."""
    if bgr.ndim == 1 and bgr[0] == bgr[1] == bgr[2]:
        p = plane(bgr[0])
        return [p, p, p]
    return [plane(bgr[..., c]) for c in range(3)]


def white_colour(surf: Surface, albedo_bgr: np.ndarray) -> Planes:
    """Unpremultiplied BGR float64 under white light: Lambert times albedo (a BGR
    triple, or a per-pixel map for a textured dish) plus a Blinn-Phong highlight."""
    spec = _dot64(surf, HALF)
    for _ in range(6):  # exponent 64 by squaring (pow is several times slower)
        spec *= spec
    spec *= SPECULAR
    shade = _lambert(surf)
    shade *= surf.px.mult

    def plane(albedo: np.ndarray) -> np.ndarray:
        col = shade * albedo
        col += spec
        return col

    return _by_channel(albedo_bgr, plane)


def dark_colour(surf: Surface, albedo_bgr: np.ndarray) -> Planes:
    """Unpremultiplied BGR float64 with the lights off (only stray light)."""
    lam = _lambert(surf)

    def plane(albedo: np.ndarray) -> np.ndarray:
        col = lam * albedo
        col *= DARK_GAIN
        return col

    return _by_channel(albedo_bgr, plane)


def uv_colour(surf: Surface, uv_bgr: np.ndarray) -> Planes:
    """Unpremultiplied BGR float32 under UV: the violet cast, brighter where the
    surface faces the lamp above. uv_bgr: a triple or a per-pixel map."""
    uvshade = np.clip(surf.wz, 0, 1)
    uvshade *= 0.4
    uvshade += 0.6
    uvshade *= surf.px.mult
    return _by_channel(uv_bgr, lambda cast: uvshade * cast)


def ink_glow(
    px: DishPixels,
    model: DishModel,
    markers_px: np.ndarray,
    marker_polys: list[np.ndarray],
    marker_facing: np.ndarray,
    draw: bool,
) -> tuple[np.ndarray | None, np.ndarray]:
    """Per-marker visibility (its centre not painted over by a higher ring) and, when
    `draw`, the glow coverage (float32 in 0..1, or None where no ink shows)."""
    ch, cw = px.idx.shape
    off = np.array([px.x0, px.y0], np.float64)
    vis = np.zeros(len(marker_polys), bool)
    glow = np.zeros((ch, cw), np.float32) if draw else None
    for i, (poly, mk) in enumerate(zip(marker_polys, model.markers, strict=True)):
        u, v = markers_px[i] - off
        iu, iv = int(round(u)), int(round(v))
        if not (0 <= iu < cw and 0 <= iv < ch) or not marker_facing[i]:
            continue
        vis[i] = px.idx[iv, iu] <= mk.ring + 2
        if not vis[i] or glow is None:
            continue
        # only the marker's own window: a few hundred pixels, not the whole dish
        lo = np.floor(poly.min(0) - off).astype(int) - 2
        hi = np.ceil(poly.max(0) - off).astype(int) + 3
        bx0, by0 = max(0, lo[0]), max(0, lo[1])
        bx1, by1 = min(cw, hi[0]), min(ch, hi[1])
        if bx1 <= bx0 or by1 <= by0:
            continue
        tmp = np.zeros((by1 - by0, bx1 - bx0), np.uint8)
        cv2.fillPoly(tmp, [to_fixed(poly - np.array([bx0, by0]), off)], 255, cv2.LINE_AA, SHIFT)
        visible_here = px.idx[by0:by1, bx0:bx1] <= mk.ring + 2
        glow[by0:by1, bx0:bx1] += np.where(visible_here, tmp.astype(np.float32) / 255.0, 0)
    if glow is None or not glow.any():
        return None, vis
    return np.clip(cv2.GaussianBlur(glow, (0, 0), 0.6), 0, 1), vis
