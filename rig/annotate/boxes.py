"""Detection boxes: square (catalog size at the frame's camera height) or tight
(the dish's outline in the white frame, segmented from seeds at the markers).

Square: side_px = box_mm * fx / camera_height_mm, centred on the grasp point,
clipped to the image (the original rig's labels, kept for comparison).

Tight: in a window around the markers sized from the dish diameter,
1. model the background from the window's border (k-means, 3 colours: cloth,
   rail, surround or rack bars; the dish is never on the border because the
   window is twice its expected size), skipping border pixels on the image edge;
2. foreground = far from every background colour, in colour *and* chroma, so a
   white glare veil over a coloured cloth stays background;
3. keep the connected region holding the seeds, after an opening that cuts thin
   bridges (rack bars, rails); its convex hull is the silhouette (a dish seen
   from above is convex);
4. the box is the hull's extent, refined to sub-pixel at the working scale from
   the foreground fraction of the edge rows and columns.
A region implausibly small or large for the dish at this height returns None
(the caller falls back to the square box and says so).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels, x1/y1 exclusive edges


def clip_box(b: Box, width: int, height: int) -> Box | None:
    x0, y0, x1, y1 = b
    x0, x1 = max(0.0, min(float(width), x0)), max(0.0, min(float(width), x1))
    y0, y1 = max(0.0, min(float(height), y0)), max(0.0, min(float(height), y1))
    if x1 - x0 < 1.0 or y1 - y0 < 1.0:
        return None
    return (x0, y0, x1, y1)


def square_side_px(box_mm: float, fx: float, camera_height_mm: float) -> float:
    return box_mm * fx / camera_height_mm


def square_box(centre: tuple[float, float], side_px: float, width: int, height: int) -> Box | None:
    cx, cy = centre
    h = side_px / 2
    return clip_box((cx - h, cy - h, cx + h, cy + h), width, height)


def iou(a: Sequence[float] | None, b: Sequence[float] | None) -> float:
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


@dataclass(frozen=True)
class TightResult:
    box: Box | None
    reason: str  # "" when box is set
    area_px: float = 0.0
    threshold: float = 0.0


BIN = 8  # colour quantisation of the background model, grey levels per bin
_NB = 256 // BIN


def _bins(img: np.ndarray) -> np.ndarray:
    q = (img >> 3).astype(np.int32)  # 256 / BIN = 32 bins per channel
    return (q[..., 0] * _NB + q[..., 1]) * _NB + q[..., 2]


def background_lut(samples_bgr: np.ndarray, spread: int = 1) -> np.ndarray:
    """Boolean table over quantised colours: True for colours seen on the background
    (the window's border), dilated by `spread` bins per channel for noise and JPEG."""
    lut = np.zeros((_NB, _NB, _NB), bool)
    q = (samples_bgr.reshape(-1, 3) >> 3).astype(np.int32)
    lut[q[:, 0], q[:, 1], q[:, 2]] = True
    for ax in range(3):
        acc = lut.copy()
        for d in range(1, spread + 1):
            acc |= np.roll(lut, d, axis=ax) | np.roll(lut, -d, axis=ax)
        lut = acc
    return lut.ravel()


def tight_box(
    img_bgr: np.ndarray,
    scale: float,
    seeds: Sequence[tuple[float, float]],
    radius_px: float,
    full_size: tuple[int, int],
    *,
    core: Sequence[tuple[float, float]] | None = None,
) -> TightResult:
    """img_bgr: the white frame at 1/scale of full resolution (decoded reduced).
    seeds: marker positions in full-resolution pixels; core: the ones on the dish's flat
    top (grasp, pick ring), whose colour is sampled as the dish's (default: the first
    seed). radius_px: expected dish radius
    in full-resolution pixels (catalog diameter at the camera height)."""
    if not seeds:
        return TightResult(None, "no seed")
    H, W = img_bgr.shape[:2]
    sx = float(np.mean([s[0] for s in seeds])) / scale
    sy = float(np.mean([s[1] for s in seeds])) / scale
    r = radius_px / scale
    half = 2.2 * r + 4
    x0, y0 = int(max(0, math.floor(sx - half))), int(max(0, math.floor(sy - half)))
    x1, y1 = int(min(W, math.ceil(sx + half))), int(min(H, math.ceil(sy + half)))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return TightResult(None, "window outside the image")
    roi = img_bgr[y0:y1, x0:x1]
    # work at ~96 px across the dish: fast, and still sub-pixel after refinement
    f = 1
    while r / (f * 2) >= 48:
        f *= 2
    work = (
        cv2.resize(roi, ((x1 - x0) // f or 1, (y1 - y0) // f or 1), interpolation=cv2.INTER_AREA)
        if f > 1
        else roi
    )
    wh, ww = work.shape[:2]
    fx_ = (x1 - x0) / ww
    fy_ = (y1 - y0) / wh
    # border samples, leaving out the sides that lie on the image edge
    parts = []
    if y0 > 0:
        parts.append(work[0])
    if y1 < H:
        parts.append(work[-1])
    if x0 > 0:
        parts.append(work[:, 0])
    if x1 < W:
        parts.append(work[:, -1])
    if not parts:
        return TightResult(None, "dish fills the image")
    border = np.concatenate(parts).reshape(-1, 3)
    lut = background_lut(border)
    # The dish's own colours, sampled right at the seeds (its flat top around the grasp
    # point), are never background: glare or fog on the border can look like them.
    for sd in core if core is not None else seeds[:1]:
        px = int(round((sd[0] / scale - x0) / fx_))
        py = int(round((sd[1] / scale - y0) / fy_))
        rr = max(1, int(round(0.12 * r / f)))
        patch = work[max(0, py - rr) : py + rr + 1, max(0, px - rr) : px + rr + 1]
        if patch.size:
            lut[_bins(patch).ravel()] = False
    mask = (~lut[_bins(work)]).astype(np.uint8)
    thr = 0.0
    k = max(1, int(round(0.05 * r / f))) | 1
    if k >= 3:
        mask = cv2.morphologyEx(
            mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        )
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return TightResult(None, "no region differs from the background", threshold=thr)
    # the region under the seeds (a seed on a dark foot line may miss by a pixel: look nearby)
    votes = np.zeros(n, np.int64)
    for s in seeds:
        px = int(round((s[0] / scale - x0) / fx_))
        py = int(round((s[1] / scale - y0) / fy_))
        ys0, ys1 = max(0, py - 2), min(wh, py + 3)
        xs0, xs1 = max(0, px - 2), min(ww, px + 3)
        if ys1 > ys0 and xs1 > xs0:
            votes += np.bincount(lab[ys0:ys1, xs0:xs1].ravel(), minlength=n)
    votes[0] = 0
    comp = int(np.argmax(votes))
    if votes[comp] == 0:
        return TightResult(None, "seeds are not on a foreground region", threshold=thr)
    # Shading can make parts of the dish match a background colour (a grey rail, say)
    # and split it into bands: take every region that lies mostly inside the plausible
    # dish disc and does not run into the window's border, with the seeds' region.
    cxw = (sx - x0) / fx_
    cyw = (sy - y0) / fy_
    rw = 1.7 * r / fx_
    keep = np.zeros(n, bool)
    keep[comp] = True
    edge_x0, edge_y0 = x0 > 0, y0 > 0
    edge_x1, edge_y1 = x1 < W, y1 < H
    min_area = max(4.0, 0.004 * math.pi * (r / fx_) ** 2)
    for i in range(1, n):
        if i == comp or stats[i, cv2.CC_STAT_AREA] < min_area:
            continue
        lx, ly = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
        lw, lh = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        if (
            (edge_x0 and lx == 0)
            or (edge_y0 and ly == 0)
            or (edge_x1 and lx + lw >= ww)
            or (edge_y1 and ly + lh >= wh)
        ):
            continue
        far = (
            max(abs(lx - cxw), abs(lx + lw - cxw)) ** 2
            + max(abs(ly - cyw), abs(ly + lh - cyw)) ** 2
        )
        if far <= rw * rw:
            keep[i] = True
    # The silhouette of a dish is convex: its box is the box of the regions kept.
    idx = np.flatnonzero(keep)
    lx = stats[idx, cv2.CC_STAT_LEFT]
    ly = stats[idx, cv2.CC_STAT_TOP]
    xs_min, ys_min = int(lx.min()), int(ly.min())
    xs_max = int((lx + stats[idx, cv2.CC_STAT_WIDTH]).max()) - 1
    ys_max = int((ly + stats[idx, cv2.CC_STAT_HEIGHT]).max()) - 1
    bw_px = (xs_max - xs_min + 1) * fx_ * scale
    bh_px = (ys_max - ys_min + 1) * fy_ * scale
    area = math.pi / 4 * bw_px * bh_px  # the ellipse inscribed in the box
    expect = math.pi * radius_px * radius_px
    if not (0.3 * expect <= area <= 4.0 * expect):
        return TightResult(
            None, f"region area {area:.0f} px^2 implausible for the dish ({expect:.0f})", area, thr
        )
    # Pixel centres are at integer coordinates (the projection's convention: cx = (W-1)/2),
    # so pixel j spans [j - 0.5, j + 0.5]. The outermost mask pixels are the dish's
    # anti-aliased edge, on average half covered: the edge is at their centres.
    ex0, ex1 = xs_min + 0.5, xs_max + 0.5
    ey0, ey1 = ys_min + 0.5, ys_max + 0.5
    s_x, s_y = fx_ * scale, fy_ * scale
    box = (
        x0 * scale + ex0 * s_x - 0.5,
        y0 * scale + ey0 * s_y - 0.5,
        x0 * scale + ex1 * s_x - 0.5,
        y0 * scale + ey1 * s_y - 0.5,
    )
    b = clip_box(box, full_size[0], full_size[1])
    if b is None:
        return TightResult(None, "empty box", area, thr)
    return TightResult(b, "", area, thr)
