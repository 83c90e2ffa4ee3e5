"""Ink markers in a UV frame: colour model, blobs, sub-pixel centroids, confidence.

The colour model scores each pixel by its chroma along the ink's direction:
``s = d · BGR`` with ``d`` a unit vector whose components sum to zero. Adding
grey to a pixel (glare, a white veil, a flashlight) leaves ``s`` unchanged, and
``d`` is chosen orthogonal to the UV LEDs' violet cast whenever the cast has a
component along the ink, so the cast and violet fog score zero or below. Only
the ink glows in its own hue, so thresholds can sit far above the background.

Centroids are weighted by the score over the blob's own pixels (hysteresis:
a blob needs a strong seed pixel, its extent is everything connected above a
lower threshold), with the local background level subtracted, so they are
sub-pixel and unbiased for symmetric blobs, blurred or not.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

DEFAULT_CAST_RGB = (70, 20, 110)  # what cheap 395 nm LEDs do to every surface
DEFAULT_MARKER_RADIUS_MM = 3.0
ABS_FLOOR = 0.0  # of full-glow ink: a marker's peak must at least lean to the ink's hue
GLARE_OK = 40.0  # grey level under which surroundings count as unwashed (UV cast, fog)
GLARE_BAD = 90.0  # above: the blob is partly saturated; its size and centre are not to be trusted


def _chroma(rgb: Sequence[float]) -> np.ndarray:
    v = np.asarray(rgb, np.float64)
    return v - v.mean()


@dataclass(frozen=True)
class ColourModel:
    """How ink looks under UV, in RGB. `direction_bgr()` is what the detector uses."""

    ink_rgb: tuple[float, float, float]
    cast_rgb: tuple[float, float, float] = DEFAULT_CAST_RGB
    seed_frac: float = 0.20  # a blob needs one pixel this far (fraction of full-glow ink) above
    grow_frac: float = 0.10  # its local background, and is everything connected above this
    min_seed: float = 16.0  # floors in grey levels: a margin over sensor and JPEG noise
    min_grow: float = 8.0
    source: str = "catalog"

    @classmethod
    def from_catalog(
        cls, ink_rgb: Sequence[int], cast_rgb: Sequence[int] | None = None
    ) -> ColourModel:
        c = tuple(float(x) for x in ink_rgb)
        cast = tuple(float(x) for x in (cast_rgb or DEFAULT_CAST_RGB))
        if np.linalg.norm(_chroma(c)) < 10:
            raise ValueError(
                f"ink colour {tuple(ink_rgb)} is too close to grey to threshold by hue"
            )
        return cls(ink_rgb=c, cast_rgb=cast)  # type: ignore[arg-type]

    def direction_rgb(self) -> np.ndarray:
        d = _chroma(self.ink_rgb)
        d /= np.linalg.norm(d)
        cast = _chroma(self.cast_rgb)
        n = np.linalg.norm(cast)
        if n > 1e-6:
            cast /= n
            along = float(d @ cast)
            if along > 0:  # the cast leans towards the ink's hue: project it out
                d = d - along * cast
                d /= max(np.linalg.norm(d), 1e-9)
        return d

    def direction_bgr(self) -> np.ndarray:
        return self.direction_rgb()[::-1].copy()

    def full_score(self) -> float:
        """Score of a pixel of fully glowing ink."""
        return float(self.direction_rgb() @ np.asarray(self.ink_rgb, np.float64))

    def thresholds(self) -> tuple[float, float]:
        full = self.full_score()
        return max(self.min_seed, self.seed_frac * full), max(self.min_grow, self.grow_frac * full)

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["direction_rgb"] = [round(float(x), 5) for x in self.direction_rgb()]
        d["full_score"] = round(self.full_score(), 3)
        return d


@dataclass(frozen=True)
class Marker:
    x: float  # sub-pixel centroid, full-resolution image pixels
    y: float
    area: int  # pixels above the grow threshold
    mass: float  # summed score above background: size-and-brightness cue (index markers ~2x)
    peak: float  # highest score
    major_px: float  # major axis (2 sigma of the weighted second moments)
    minor_px: float
    confidence: float  # 0..1
    glare: float = 0.0  # grey level added around the blob (min channel of its surroundings)

    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)


@dataclass(frozen=True)
class MarkerLimits:
    """Blob area limits in pixels, from the expected marker size at this frame."""

    min_area: float
    max_area: float
    expected_area: float

    @classmethod
    def for_scale(
        cls, px_per_mm: float, radius_mm: float = DEFAULT_MARKER_RADIUS_MM, index_area: float = 2.0
    ) -> MarkerLimits:
        r = radius_mm * px_per_mm
        a = math.pi * r * r
        # Small: foreshortened rim markers, partly occluded ones. Large: the index
        # markers (index_area x), bloom, motion blur. Nothing bigger is ink.
        return cls(
            min_area=max(1.0, 0.08 * a),
            max_area=max(12.0, 6.0 * index_area * a + 8 * r),
            expected_area=a,
        )


def score_image(img_bgr: np.ndarray, model: ColourModel) -> np.ndarray:
    """Ink score per pixel, float32 (negative = not ink)."""
    d = model.direction_bgr().astype(np.float32).reshape(1, 3)
    return cv2.transform(img_bgr.astype(np.float32) if img_bgr.dtype != np.float32 else img_bgr, d)


def downsample(img: np.ndarray, f: int) -> np.ndarray:
    """Box-average by a power of two; halving with INTER_LINEAR is an exact 2x2 mean and
    several times faster than INTER_AREA at 4x."""
    out = img
    while f > 1:
        h, w = out.shape[:2]
        out = cv2.resize(out, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_LINEAR)
        f //= 2
    return out


def pyramid(img: np.ndarray, levels: int) -> list[np.ndarray]:
    """img, img/2, img/4, ... (exact 2x2 means)."""
    out = [img]
    for _ in range(levels):
        h, w = out[-1].shape[:2]
        if w < 2 or h < 2:
            break
        out.append(cv2.resize(out[-1], (w // 2, h // 2), interpolation=cv2.INTER_LINEAR))
    return out


def coarse_factor(width: int) -> int:
    """Downsampling for the candidate search: markers stay >= ~1.5 px across."""
    return 4 if width >= 1200 else 2 if width >= 560 else 1


def _candidates(
    img_bgr: np.ndarray,
    model: ColourModel,
    f: int,
    max_radius_px: float,
    small: np.ndarray | None = None,
) -> list[tuple[int, int, int, int, float]]:
    """Coarse search: local-contrast (white top-hat) of the score at 1/f scale.

    Returns full-resolution search windows (x0, y0, x1, y1, strength)."""
    h, w = img_bgr.shape[:2]
    if small is None:
        small = downsample(img_bgr, f)
    d = model.direction_bgr().astype(np.float32) * 0.5
    m = np.array([[d[0], d[1], d[2], 128.0]], np.float32)
    s8 = cv2.transform(small, m)  # 0.5*s + 128, saturated
    k = int(2 * math.ceil(1.6 * max_radius_px / f) + 3)
    th = cv2.morphologyEx(s8, cv2.MORPH_TOPHAT, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    _, grow_t = model.thresholds()
    coarse_t = max(2.0, 0.5 * 0.35 * grow_t)  # in the half-scaled units of s8
    _, mask = cv2.threshold(th, coarse_t, 255, cv2.THRESH_BINARY)
    if cv2.countNonZero(mask) == 0:
        return []
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    out: list[list[float]] = []
    # the window must hold the whole blob and some background around it
    margin = int(math.ceil(max_radius_px)) + f + 2
    for i in range(1, n):
        x0, y0 = int(stats[i, cv2.CC_STAT_LEFT]), int(stats[i, cv2.CC_STAT_TOP])
        bw, bh = int(stats[i, cv2.CC_STAT_WIDTH]), int(stats[i, cv2.CC_STAT_HEIGHT])
        X0, Y0 = max(0, x0 * f - margin), max(0, y0 * f - margin)
        X1, Y1 = min(w, (x0 + bw) * f + margin), min(h, (y0 + bh) * f + margin)
        out.append([X0, Y0, X1, Y1, float(stats[i, cv2.CC_STAT_AREA])])
    return [(int(r[0]), int(r[1]), int(r[2]), int(r[3]), r[4]) for r in _merge(out)]


def _merge(rects: list[list[float]]) -> list[list[float]]:
    """Union overlapping windows so that no blob is cut by a window's edge."""
    rects = sorted(rects)
    merged = True
    while merged and len(rects) > 1:
        merged = False
        out: list[list[float]] = []
        for r in rects:
            for o in out:
                if r[0] < o[2] and o[0] < r[2] and r[1] < o[3] and o[1] < r[3]:
                    o[0], o[1] = min(o[0], r[0]), min(o[1], r[1])
                    o[2], o[3] = max(o[2], r[2]), max(o[3], r[3])
                    o[4] += r[4]
                    merged = True
                    break
            else:
                out.append(list(r))
        rects = out
    return rects


def detect_markers(
    img_bgr: np.ndarray,
    model: ColourModel,
    limits: MarkerLimits | None = None,
    *,
    max_markers: int = 24,
    coarse: int | None = None,
    coarse_img: np.ndarray | None = None,
) -> list[Marker]:
    """Every ink blob in a UV frame (BGR uint8), biggest (mass) first.

    Coarse candidates at 1/f scale, then per window at full resolution: score
    relative to the window's border (the local background), hysteresis, area
    limits, a weighted centroid over the blob and its soft edge."""
    w = img_bgr.shape[1]
    f = coarse_factor(w) if coarse is None else coarse
    max_r = math.sqrt(limits.max_area / math.pi) if limits is not None else 0.03 * w
    seed_t, grow_t = model.thresholds()
    full = model.full_score()
    d = model.direction_bgr().astype(np.float32).reshape(1, 3)
    kern = np.ones((3, 3), np.uint8)
    found: list[Marker] = []
    windows = _candidates(img_bgr, model, f, max_r, coarse_img)
    if len(windows) > 8 * max_markers:  # a frame full of junk: look at the strongest only
        windows = sorted(windows, key=lambda c: -c[4])[: 8 * max_markers]
    for X0, Y0, X1, Y1, _ in windows:
        roi = img_bgr[Y0:Y1, X0:X1]
        s = cv2.transform(roi.astype(np.float32), d)
        border = np.concatenate([s[0], s[-1], s[1:-1, 0], s[1:-1, -1]])
        bg = float(np.median(border))
        # UV light leaves every surface violet, with a dark green channel; grey added by a
        # glare spot lifts the smallest channel: that is how much the blob is washed out
        rb = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])
        glare = float(np.median(rb.min(axis=1)))
        c = s - bg
        grow = (c > grow_t).astype(np.uint8)
        if not grow.any():
            continue
        n, lab, st, _ = cv2.connectedComponentsWithStats(grow, connectivity=8, ltype=cv2.CV_32S)
        hh, ww = s.shape
        for i in range(1, n):
            area = int(st[i, cv2.CC_STAT_AREA])
            if limits is not None and not (limits.min_area <= area <= limits.max_area):
                continue
            bx0, by0 = int(st[i, cv2.CC_STAT_LEFT]), int(st[i, cv2.CC_STAT_TOP])
            bx1 = bx0 + int(st[i, cv2.CC_STAT_WIDTH])
            by1 = by0 + int(st[i, cv2.CC_STAT_HEIGHT])
            ox0, oy0 = max(0, bx0 - 3), max(0, by0 - 3)
            ox1, oy1 = min(ww, bx1 + 3), min(hh, by1 + 3)
            lab_b = lab[oy0:oy1, ox0:ox1]
            c_b = c[oy0:oy1, ox0:ox1]
            own = lab_b == i
            peak = float(c_b[own].max())
            if peak < seed_t:
                continue
            # and in absolute terms it leans to the ink's hue: a violet surface next to a
            # darker violet one (a dish edge) has contrast but no ink in it
            if float(s[oy0:oy1, ox0:ox1][own].max()) < ABS_FLOOR * full:
                continue
            near = cv2.dilate(own.astype(np.uint8), kern, iterations=2).astype(bool) & (
                (lab_b == 0) | own
            )
            wgt = np.where(near, np.clip(c_b - 0.5 * grow_t, 0, None), 0).astype(np.float64)
            msum = wgt.sum()
            if msum <= 0:
                continue
            yy, xx = np.mgrid[oy0:oy1, ox0:ox1]
            cx = float((wgt * xx).sum() / msum)
            cy = float((wgt * yy).sum() / msum)
            dx, dy = xx - cx, yy - cy
            cxx = float((wgt * dx * dx).sum() / msum)
            cyy = float((wgt * dy * dy).sum() / msum)
            cxy = float((wgt * dx * dy).sum() / msum)
            gx, gy = cx + X0, cy + Y0
            if any(abs(mk.x - gx) < 1.5 and abs(mk.y - gy) < 1.5 for mk in found):
                continue  # the same blob seen from two overlapping windows
            tr, det = cxx + cyy, cxx * cyy - cxy * cxy
            disc = math.sqrt(max(0.0, tr * tr / 4 - det))
            l1, l2 = tr / 2 + disc, max(0.0, tr / 2 - disc)
            conf = min(1.0, peak / max(1e-6, 0.5 * full)) * max(
                0.0, min(1.0, 1.0 - (glare - GLARE_OK) / 100.0)
            )
            if limits is not None and limits.expected_area > 0:
                ratio = area / limits.expected_area
                if ratio > 4:
                    conf *= math.exp(-0.5 * math.log(ratio / 4) ** 2)
                elif ratio < 0.25:
                    conf *= ratio / 0.25
            found.append(
                Marker(
                    x=gx,
                    y=gy,
                    area=area,
                    mass=float(msum),
                    peak=peak,
                    major_px=4.0 * math.sqrt(l1),
                    minor_px=4.0 * math.sqrt(l2),
                    confidence=round(conf, 4),
                    glare=glare,
                )
            )
    found.sort(key=lambda mk: -mk.mass)
    return found[:max_markers]


# --- calibration --------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    model: ColourModel
    frames: int
    ink_pixels: int
    background_p999: float
    ink_peak_median: float
    note: str = ""


def calibrate(
    frames_bgr: Iterable[np.ndarray],
    prior: ColourModel,
    *,
    max_pixels_per_frame: int = 4000,
) -> Calibration:
    """Refine the colour model from UV frames of a session.

    1. The cast is the median colour of the UV frames (every surface is violet).
    2. Ink pixels are those the prior scores above its grow threshold, that lie in
       blobs with a seed (so noise is excluded); the ink colour is their
       score-weighted mean, lifted to full glow.
    3. Thresholds: the seed sits at least 4x above the 99.9th percentile of the
       background's score, and never below the prior's floors.
    """
    casts: list[np.ndarray] = []
    ink_sum = np.zeros(3)
    ink_w = 0.0
    peaks: list[float] = []
    bg_hi: list[float] = []
    n_frames = 0
    n_pix = 0
    for img in frames_bgr:
        n_frames += 1
        small = img[::4, ::4].reshape(-1, 3).astype(np.float64)
        casts.append(np.median(small, axis=0)[::-1])  # RGB
        marks = detect_markers(img, prior, None)
        s = score_image(img, prior)
        _, grow_t = prior.thresholds()
        mask = s > grow_t
        bg = s[~cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)]
        if bg.size:
            bg_hi.append(float(np.percentile(bg[:: max(1, bg.size // 20000)], 99.9)))
        if not marks:
            continue
        peaks.extend(mk.peak for mk in marks)
        ys, xs = np.nonzero(mask)
        if ys.size > max_pixels_per_frame:
            sel = np.linspace(0, ys.size - 1, max_pixels_per_frame).astype(int)
            ys, xs = ys[sel], xs[sel]
        px = img[ys, xs].astype(np.float64)[:, ::-1]  # RGB
        wts = s[ys, xs].astype(np.float64)
        ink_sum += (px * wts[:, None]).sum(0)
        ink_w += wts.sum()
        n_pix += int(ys.size)
    if n_frames == 0:
        return Calibration(
            prior, 0, 0, 0.0, 0.0, "no UV frames to calibrate from; kept the catalog model"
        )
    cast = tuple(float(round(c, 1)) for c in np.median(np.array(casts), axis=0))
    model = replace(prior, cast_rgb=cast, source="calibrated")  # type: ignore[arg-type]
    note = ""
    if ink_w > 0 and n_pix >= 20:
        mean = ink_sum / ink_w
        # lift towards full glow: keep the hue, scale the brightest channel to the prior's
        scale = max(prior.ink_rgb) / max(1.0, mean.max())
        ink = tuple(float(round(min(255.0, c * scale), 1)) for c in mean)
        if np.linalg.norm(_chroma(ink)) >= 10:
            model = replace(model, ink_rgb=ink)  # type: ignore[arg-type]
        else:
            note = "ink pixels look grey; kept the catalog ink colour"
    else:
        note = "no ink found with the catalog colour; kept it"
    bg999 = float(np.median(bg_hi)) if bg_hi else 0.0
    model = replace(
        model, min_seed=max(prior.min_seed, 4.0 * bg999), min_grow=max(prior.min_grow, 2.0 * bg999)
    )
    return Calibration(
        model=model,
        frames=n_frames,
        ink_pixels=n_pix,
        background_p999=round(bg999, 3),
        ink_peak_median=round(float(np.median(peaks)), 3) if peaks else 0.0,
        note=note,
    )
