"""Detection boxes: square (catalog size at the frame's camera height) or tight
(the dish's outline in the white frame, segmented from seeds at the markers).

Square: side_px = box_mm * fx / camera_height_mm, centred on the grasp point,
clipped to the image (the original rig's labels, kept for comparison).

Tight, two estimates (see tight_box): a circle fitted by RANSAC to the sharp colour
edges along rays from the markers (fog and glare are smooth, rack bars and rails are
straight: neither fits a dish-sized circle), and the colour region: in a window around
the markers, every colour not seen on the window's border (the dish is never on the
border because the window is twice its expected size), the connected region holding
the seeds after an opening that cuts thin bridges (rack bars, rails), plus regions
inside the plausible disc; the box is the extent of what is kept (a dish seen from
above is convex).
A region implausibly small or large for the dish at this height returns None
(the caller falls back to the square box and says so).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from rig.annotate.medians import median1d
from rig.annotate.outline import _bins, background_lut, fit_outline

Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels, x1/y1 exclusive edges
Ellipse = tuple[float, float, float, float, float]  # cx, cy, semi-axis w, semi-axis h, degrees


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


def _tight_colours(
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


def tight_box(
    img_bgr: np.ndarray,
    scale: float,
    seeds: Sequence[tuple[float, float]],
    radius_px: float,
    full_size: tuple[int, int],
    *,
    core: Sequence[tuple[float, float]] | None = None,
    first: tuple[Box, float, float, Ellipse] | None = None,
) -> TightResult:
    """img_bgr: the white frame at 1/scale of full resolution (decoded reduced).
    seeds: marker positions in full-resolution pixels; core: the ones on the dish's flat
    top (grasp, pick ring), whose colour is sampled as the dish's (default: the first
    seed). radius_px: expected dish radius in full-resolution pixels (catalog diameter
    at the camera height). first: the edge fit already made around the seeds (the
    dish's silhouette), if any.

    Two estimates: the region of colours not on the window's border (precise when the
    background is uniform and clear), and a circle fitted to the sharp edges around the
    markers (fog and glare are smooth, so they make no edge; rack bars and rails make
    straight ones that do not fit a circle of the dish's size). Where they disagree and
    the circle is well supported, the circle's box is taken."""
    if not seeds:
        return TightResult(None, "no seed")
    out = _outline_box(img_bgr, scale, seeds, radius_px, full_size, first)
    if out is not None:
        return out
    if first is None:
        first = edge_circle_box(img_bgr, scale, seeds, radius_px, full_size)
    if first is not None and first[1] >= EDGE_SUPPORT_SURE:
        return _from_fit(first[0])
    res = _tight_colours(img_bgr, scale, seeds, radius_px, full_size, core=core)
    fit = first
    if res.box is not None:
        centre = ((res.box[0] + res.box[2]) / 2, (res.box[1] + res.box[3]) / 2)
        alt = edge_circle_box(
            img_bgr, scale, seeds, radius_px, full_size, centre=centre, rival=res.box
        )
        if alt is not None:
            if alt[2] + EDGE_MARGIN >= max(alt[1], fit[1] if fit else 0.0):
                return res  # the colour region's outline is as well supported by edges
            if fit is None or alt[1] > fit[1]:
                fit = alt
    if fit is None or fit[1] < EDGE_SUPPORT:
        return res
    if res.box is not None and iou(res.box, fit[0]) >= EDGE_AGREE:
        return res
    return _from_fit(fit[0])


OUTLINE_SUPPORT = 0.6  # of the rays in the image: the outline ellipse is taken from here


def _outline_box(
    img_bgr: np.ndarray,
    scale: float,
    seeds: Sequence[tuple[float, float]],
    radius_px: float,
    full_size: tuple[int, int],
    first: tuple[Box, float, float, Ellipse] | None,
) -> TightResult | None:
    """The box of the outline ellipse (rig.annotate.outline), refined from the silhouette's
    when there is one; None when no ellipse explains OUTLINE_SUPPORT of the rays."""
    mx = float(np.mean([s[0] for s in seeds]))
    my = float(np.mean([s[1] for s in seeds]))
    prior = first[3] if first is not None else None
    centre = (mx, my)
    if prior is not None and _inside(prior, mx, my, 0.5):
        centre = (prior[0], prior[1])  # rays from the outline's centre meet it squarely
    o = fit_outline(img_bgr, scale, centre, radius_px, full_size, prior=prior)
    if centre != (mx, my) and first is not None and first[1] < OUTLINE_SUPPORT:
        # a weak silhouette's centre can lie far off the dish's (haze and glare on a
        # textured cloth): the rays from the markers' centre are tried too
        alt = fit_outline(img_bgr, scale, (mx, my), radius_px, full_size, prior=prior)
        if alt is not None and (o is None or alt.support > o.support):
            o = alt
    if o is None or o.support < OUTLINE_SUPPORT:
        return None
    b = clip_box(o.box, full_size[0], full_size[1])
    if b is None:
        return None
    return TightResult(b, "", math.pi * o.ellipse[2] * o.ellipse[3], 0.0)


def _inside(e: Ellipse, x: float, y: float, frac: float) -> bool:
    """(x, y) lies inside the ellipse shrunk to `frac` of its size."""
    t = math.radians(e[4])
    dx, dy = x - e[0], y - e[1]
    u = dx * math.cos(t) + dy * math.sin(t)
    v = -dx * math.sin(t) + dy * math.cos(t)
    return (u / (frac * e[2])) ** 2 + (v / (frac * e[3])) ** 2 <= 1.0


def _from_fit(b: Box) -> TightResult:
    return TightResult(b, "", math.pi / 4 * (b[2] - b[0]) * (b[3] - b[1]), 0.0)


# supports: fractions of the rays (with their circle point in the image) whose edge lies
# on the fitted circle
EDGE_AGREE = 0.93  # the colour region is kept where the circle's box agrees with it this well
EDGE_SUPPORT = 0.45  # below: the circle is not used
EDGE_MARGIN = 0.05  # the colour region's ellipse, this close to the circle's support, wins
EDGE_SUPPORT_SURE = 0.6  # above: the circle is taken without computing the colour region
_RAYS = 72
# the rays' directions, made once (float32, as the fit has always used them)
_ANG = np.linspace(0, 2 * np.pi, _RAYS, endpoint=False).astype(np.float32)
_COS, _SIN = np.cos(_ANG), np.sin(_ANG)
_RAY_ID = np.arange(_RAYS)
_HYPOTHESES = 120  # RANSAC circles through three edge points


@functools.lru_cache(maxsize=1024)
def _triples(seed: int, n: int) -> np.ndarray:
    """The RANSAC's point triples for n edge points: the draws of a fresh
    default_rng(seed), made once per (seed, n) (making the generator costs more than
    the fit's arithmetic). Read-only: shared between calls."""
    tri = np.random.default_rng(seed).integers(0, n, (_HYPOTHESES, 3))
    tri.flags.writeable = False
    return tri


def _mean_xy(pts: Sequence[tuple[float, float]]) -> tuple[float, float]:
    """np.mean of the points' x and y (one point: itself, without numpy's overhead)."""
    if len(pts) == 1:
        return float(pts[0][0]), float(pts[0][1])
    return float(np.mean([s[0] for s in pts])), float(np.mean([s[1] for s in pts]))


def edge_circle_box(
    img_bgr: np.ndarray,
    scale: float,
    seeds: Sequence[tuple[float, float]],
    radius_px: float,
    full_size: tuple[int, int],
    *,
    centre: tuple[float, float] | None = None,
    seed_rng: int = 0,
    rival: Box | None = None,
    work_r: float = 48.0,
    rel_edge: float = 0.0,
    size: tuple[float, float] = (0.8, 1.35),
) -> tuple[Box, float, float, Ellipse] | None:
    """The box of an ellipse fitted (RANSAC circle, then least squares) to the strongest
    colour edges along rays from the markers' centre, at radii plausible for the dish.
    Returns (box in full-resolution pixels, fraction of rays supporting it, the same
    fraction for the ellipse inscribed in `rival`, 0 without one, the ellipse) or None.
    work_r: the fit runs at a reduction where the dish's radius is work_r..2 work_r px.
    rel_edge: edges count from this fraction of the median ray's strongest step (0: from
    a fixed 18 grey levels). size: the circle's radius range, of radius_px (the ellipse
    refined from it may exceed it by 0.05 either way; the rays run to 1.75 radii, or
    0.1 beyond its top)."""
    H, W = img_bgr.shape[:2]
    cx, cy = _mean_xy(seeds) if centre is None else centre
    r = radius_px / scale
    sx, sy = (cx - (scale - 1) / 2) / scale, (cy - (scale - 1) / 2) / scale
    # rays run to this many radii: the same rays (and so the same relative edge threshold)
    # for every range up to 1.65 radii, a step's 1 px beyond it for any larger
    reach = max(1.75, size[1] + 0.1)
    half = (reach + 0.15) * r + 4
    x0, y0 = int(max(0, math.floor(sx - half))), int(max(0, math.floor(sy - half)))
    x1, y1 = int(min(W, math.ceil(sx + half))), int(min(H, math.ceil(sy + half)))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    f = 1
    while r / (f * 2) >= work_r:
        f *= 2
    roi = img_bgr[y0:y1, x0:x1]
    work = (
        cv2.resize(roi, ((x1 - x0) // f or 1, (y1 - y0) // f or 1), interpolation=cv2.INTER_AREA)
        if f > 1
        else roi
    )
    work = cv2.GaussianBlur(work, (3, 3), 0)
    rw = r / f
    # centre in work pixel coordinates (pixel centres at integers)
    cwx = ((sx - x0) - (f - 1) / 2) / f
    cwy = ((sy - y0) - (f - 1) / 2) / f
    rho = np.arange(0.45 * rw, reach * rw, 0.5, dtype=np.float32)
    ca, sa = _COS[:, None], _SIN[:, None]
    mx = (cwx + ca * rho[None, :]).astype(np.float32)
    my = (cwy + sa * rho[None, :]).astype(np.float32)
    prof = cv2.remap(work, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    prof = prof.astype(np.float32)
    inside = (mx >= 0) & (my >= 0) & (mx <= work.shape[1] - 1) & (my <= work.shape[0] - 1)
    d = prof[:, 2:] - prof[:, :-2]
    d *= d
    g = np.sqrt(d[..., 0] + d[..., 1] + d[..., 2])  # colour step over 1 px, at rho[1:-1]
    g[~(inside[:, 2:] & inside[:, :-2])] = 0
    # local maxima, the 3 strongest per ray
    # rel_edge: relative to this dish's own outline, the median ray's strongest step (haze
    # and a dim exposure scale every step alike)
    g_min = max(4.0, rel_edge * median1d(g.max(axis=1))) if rel_edge > 0 else 18.0
    loc = (g[:, 1:-1] >= g[:, :-2]) & (g[:, 1:-1] > g[:, 2:]) & (g[:, 1:-1] >= g_min)
    gl = np.where(loc, g[:, 1:-1], 0)
    k = 3
    idx = np.argsort(-gl, axis=1)[:, :k]
    val = np.take_along_axis(gl, idx, axis=1)
    ok = val > 0
    if ok.any(axis=1).sum() < 0.3 * _RAYS:
        return None
    # sub-pixel peak (parabola through the neighbours)
    j = idx + 1  # index into g
    gm = np.take_along_axis(g, j - 1, axis=1)
    g0 = np.take_along_axis(g, j, axis=1)
    gp = np.take_along_axis(g, j + 1, axis=1)
    den = gm - 2 * g0 + gp
    off = np.where(np.abs(den) > 1e-6, 0.5 * (gm - gp) / np.where(den == 0, 1, den), 0.0)
    off = np.clip(off, -0.5, 0.5)
    rr = rho[0] + (j + 1 + off) * 0.5  # g[:, i] is the step at rho[i + 1]
    px = (cwx + ca * rr)[ok]
    py = (cwy + sa * rr)[ok]
    ray = np.broadcast_to(_RAY_ID[:, None], ok.shape)[ok]
    wgt = val[ok]
    n = px.size
    if n < 6:
        return None
    px = px.astype(np.float32)
    py = py.astype(np.float32)
    tri = _triples(seed_rng, n)
    ax_, ay_ = px[tri[:, 0]], py[tri[:, 0]]
    bx_, by_ = px[tri[:, 1]], py[tri[:, 1]]
    qx_, qy_ = px[tri[:, 2]], py[tri[:, 2]]
    dd = 2 * (ax_ * (by_ - qy_) + bx_ * (qy_ - ay_) + qx_ * (ay_ - by_))
    good = np.abs(dd) > 1e-3
    dd = np.where(good, dd, 1.0)
    a2, b2, q2 = ax_**2 + ay_**2, bx_**2 + by_**2, qx_**2 + qy_**2
    ux = (a2 * (by_ - qy_) + b2 * (qy_ - ay_) + q2 * (ay_ - by_)) / dd
    uy = (a2 * (qx_ - bx_) + b2 * (ax_ - qx_) + q2 * (bx_ - ax_)) / dd
    ur = np.hypot(ax_ - ux, ay_ - uy)
    good &= (ur >= size[0] * rw) & (ur <= size[1] * rw)
    good &= np.hypot(ux - cwx, uy - cwy) <= 0.6 * rw
    if not good.any():
        return None
    ux, uy, ur = ux[good], uy[good], ur[good]
    tol = 1.5
    res_ = np.abs(np.hypot(px[None, :] - ux[:, None], py[None, :] - uy[:, None]) - ur[:, None])
    inl = res_ <= tol
    # support: rays with an inlier (one vote per ray), ties broken by edge strength
    votes = np.zeros((ux.size, _RAYS), bool)
    hi, ci = np.nonzero(inl)
    votes[hi, ray[ci]] = True
    score = votes.sum(axis=1) + 1e-3 * (inl * wgt[None, :]).sum(axis=1) / max(1.0, wgt.sum())
    b = int(np.argmax(score))
    # refine: least squares ellipse on the inliers (one per ray: the nearest to the circle)
    pick = _nearest_per_ray(res_[b], ray, 2.0)
    # rays whose point on the circle lies outside the image cannot support it
    vx = ux[b] + ur[b] * _COS
    vy = uy[b] + ur[b] * _SIN
    seen = (vx >= 0) & (vy >= 0) & (vx <= work.shape[1] - 1) & (vy <= work.shape[0] - 1)
    denom = max(_RAYS // 2, int(seen.sum()))
    support = pick.size / denom
    rival_support = 0.0
    if rival is not None:
        # the rival box's inscribed ellipse, in work pixels, scored on the same edges
        def to_work(v: float, o: int) -> float:
            return ((v - (scale - 1) / 2) / scale - o - (f - 1) / 2) / f

        rx0, rx1 = to_work(rival[0], x0), to_work(rival[2], x0)
        ry0, ry1 = to_work(rival[1], y0), to_work(rival[3], y0)
        ecx, ecy = (rx0 + rx1) / 2, (ry0 + ry1) / 2
        eax, eay = max(1.0, (rx1 - rx0) / 2), max(1.0, (ry1 - ry0) / 2)
        q = np.hypot((px - ecx) / eax, (py - ecy) / eay)
        near = np.abs(q - 1) * min(eax, eay) <= tol
        rival_support = np.unique(ray[near]).size / denom
    if pick.size < 8:
        return None
    pts = np.stack([px[pick], py[pick]], axis=1).astype(np.float32)
    (ex, ey), (ew, eh), ea = cv2.fitEllipse(pts)
    if not ((size[0] - 0.05) * rw <= min(ew, eh) / 2 and max(ew, eh) / 2 <= (size[1] + 0.05) * rw):
        ex, ey, ew, eh, ea = float(ux[b]), float(uy[b]), 2 * float(ur[b]), 2 * float(ur[b]), 0.0
    t = math.radians(ea)
    hx = math.hypot(ew / 2 * math.cos(t), eh / 2 * math.sin(t))
    hy = math.hypot(ew / 2 * math.sin(t), eh / 2 * math.cos(t))

    def to_full_x(xw: float) -> float:
        return (x0 + xw * f + (f - 1) / 2) * scale + (scale - 1) / 2

    def to_full_y(yw: float) -> float:
        return (y0 + yw * f + (f - 1) / 2) * scale + (scale - 1) / 2

    box = (to_full_x(ex - hx), to_full_y(ey - hy), to_full_x(ex + hx), to_full_y(ey + hy))
    bb = clip_box(box, full_size[0], full_size[1])
    if bb is None:
        return None
    kf = f * scale
    ellipse = (to_full_x(ex), to_full_y(ey), ew / 2 * kf, eh / 2 * kf, float(ea))
    return bb, support, rival_support, ellipse


def _nearest_per_ray(res: np.ndarray, ray: np.ndarray, tol: float) -> np.ndarray:
    """Indices (ascending) of each ray's point nearest the circle (residual `res`, the
    first such point on a tie), among the points within `tol` of it."""
    sel = np.flatnonzero(res <= tol)
    order = np.lexsort((sel, res[sel], ray[sel]))  # by ray, then residual, then index
    s = sel[order]
    r = ray[s]
    first = np.ones(s.size, bool)
    first[1:] = r[1:] != r[:-1]
    return np.sort(s[first])


# --- the dish's silhouette in the white frame: where markers may be -------------------------

# The silhouette's size tolerance: its semi-major axis at least SILHOUETTE_FIT[0] of the
# rim's radius were the rim on the floor (a rim never looks smaller: tilt foreshortens
# the minor axis only), its semi-minor axis at most SILHOUETTE_FIT[1] of the rim's radius
# at the highest the rim can stand (rim_radius_range). The 10 % either way is the fit's
# own error and the wall perspective shows beside the rim off the axis: measured, right
# silhouettes' major axes lie 0.96-1.01 of the floor's radius on photo sessions (flat
# dishes on the floor), 1.07-1.39 on the simulated rig's raised ones; a circle fitted
# inside a textured dish (pebbles) came out 0.85.
# Without heights (a job made by hand): SILHOUETTE_RADIUS of the catalog radius at the
# camera height, as if the rim could stand up to 0.26 of the camera height.
SILHOUETTE_FIT = (0.9, 1.1)
SILHOUETTE_RADIUS = (0.8, 1.35)
SILHOUETTE_SUPPORT = 0.35  # fraction of rays whose edge lies on the fitted outline
SILHOUETTE_WORK_R = 20.0  # the outline is fitted where the dish's radius is 20-40 px


@dataclass(frozen=True)
class Silhouette:
    """The dish's outline in a white frame, full-resolution pixels: an ellipse fitted to
    the sharp colour edges around a centre, with the fraction of rays supporting it."""

    cx: float
    cy: float
    a: float  # semi-axes along the ellipse's own axes
    b: float
    angle_deg: float
    support: float
    box: Box
    fit: tuple[Box, float, float, Ellipse]  # as edge_circle_box returned it

    def contains(self, x: float, y: float, grow_px: float = 0.0) -> bool:
        t = math.radians(self.angle_deg)
        dx, dy = x - self.cx, y - self.cy
        u = dx * math.cos(t) + dy * math.sin(t)
        v = -dx * math.sin(t) + dy * math.cos(t)
        return (u / (self.a + grow_px)) ** 2 + (v / (self.b + grow_px)) ** 2 <= 1.0

    def mask(
        self, shape: tuple[int, int], f: float, origin: tuple[int, int], grow_px: float
    ) -> np.ndarray:
        """uint8 mask (255 inside) of the ellipse grown by grow_px (full-resolution pixels),
        drawn in an image 1/f of full resolution whose pixel (0, 0) is `origin` there."""
        m = np.zeros(shape, np.uint8)
        sh = 4  # cv2.ellipse's fixed-point sub-pixel bits
        cx = ((self.cx - (f - 1) / 2) / f - origin[0]) * (1 << sh)
        cy = ((self.cy - (f - 1) / 2) / f - origin[1]) * (1 << sh)
        ax = (self.a + grow_px) / f * (1 << sh)
        ay = (self.b + grow_px) / f * (1 << sh)
        cv2.ellipse(
            m,
            (int(round(cx)), int(round(cy))),
            (max(1, int(round(ax))), max(1, int(round(ay)))),
            self.angle_deg,
            0,
            360,
            255,
            -1,
            cv2.LINE_8,
            sh,
        )
        return m


def rim_radius_range(
    diameter_mm: float, fx: float, camera_height_mm: float, rim_max_mm: float
) -> tuple[float, float]:
    """The rim's radius in pixels at the lowest and the highest it can stand: on the floor,
    and `rim_max_mm` above it (never nearer the camera than 50 mm)."""
    r = diameter_mm / 2 * fx
    return r / camera_height_mm, r / max(50.0, camera_height_mm - rim_max_mm)


def silhouette_bounds(
    radius_px: float, rim_range: tuple[float, float] | None
) -> tuple[float, float]:
    """(least semi-major axis, largest semi-minor axis) of a dish's silhouette, full-
    resolution pixels: SILHOUETTE_FIT of the rim's radius range, or without one
    SILHOUETTE_RADIUS of radius_px."""
    if rim_range is None:
        return SILHOUETTE_RADIUS[0] * radius_px, SILHOUETTE_RADIUS[1] * radius_px
    return SILHOUETTE_FIT[0] * rim_range[0], SILHOUETTE_FIT[1] * rim_range[1]


def dish_silhouette(
    img_bgr: np.ndarray,
    scale: float,
    centre: tuple[float, float],
    radius_px: float,
    full_size: tuple[int, int],
    rim_range: tuple[float, float] | None = None,
) -> Silhouette | None:
    """The dish's outline near `centre` (full-resolution pixels) in the white frame decoded
    at 1/scale, of a size within silhouette_bounds(radius_px, rim_range), supported by at
    least SILHOUETTE_SUPPORT of the rays; None when there is no such outline."""
    lo, hi = silhouette_bounds(radius_px, rim_range)
    # coarser than the box's fit: fine texture and JPEG blocks make no edges there
    fit = edge_circle_box(
        img_bgr,
        scale,
        [centre],
        radius_px,
        full_size,
        work_r=SILHOUETTE_WORK_R,
        rel_edge=0.3,
        size=(lo / radius_px, hi / radius_px),
    )
    if fit is None or fit[1] < SILHOUETTE_SUPPORT:
        return None
    ex, ey, a, b, ang = fit[3]
    if not (lo <= max(a, b) and min(a, b) <= hi):
        return None
    return Silhouette(ex, ey, a, b, ang, fit[1], fit[0], fit)


def track_silhouette(
    img_bgr: np.ndarray,
    scale: float,
    track: tuple[float, float, float],
    radius_px: float,
    full_size: tuple[int, int],
    rim_range: tuple[float, float] | None = None,
) -> Silhouette | None:
    """The silhouette predicted from the dish's track (/track/dish: centre and mean radius
    in full-resolution pixels) where the white frame's own search found none: the
    outline fitted from the track's circle when one explains SILHOUETTE_SUPPORT of the
    rays, else the track's circle itself. None when the track's radius is not within
    silhouette_bounds(radius_px, rim_range) (it tracks something else)."""
    tx, ty, tr = track
    lo, hi = silhouette_bounds(radius_px, rim_range)
    if not (lo <= tr <= hi):
        return None
    o = fit_outline(
        img_bgr,
        scale,
        (tx, ty),
        radius_px,
        full_size,
        prior=(tx, ty, tr, tr, 0.0),
        traced_alone=False,
    )
    if o is not None and o.support >= SILHOUETTE_SUPPORT:
        e = o.ellipse
        fit = (o.box, o.support, 0.0, e)
        return Silhouette(e[0], e[1], e[2], e[3], e[4], o.support, o.box, fit)
    box = (tx - tr, ty - tr, tx + tr, ty + tr)
    return Silhouette(tx, ty, tr, tr, 0.0, 0.0, box, (box, 0.0, 0.0, (tx, ty, tr, tr, 0.0)))


def contain_points(box: Box, points: Sequence[tuple[float, float]], width: int, height: int) -> Box:
    """The box grown to hold every point with its pixel (pixel centres at integers)."""
    x0, y0, x1, y1 = box
    for x, y in points:
        x0, y0 = min(x0, x - 0.5), min(y0, y - 0.5)
        x1, y1 = max(x1, x + 0.5), max(y1, y + 0.5)
    return clip_box((x0, y0, x1, y1), width, height) or box
