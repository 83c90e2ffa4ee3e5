"""Ink markers in a UV frame: colour model, local detection, sub-pixel centroids.

The colour model scores each pixel by its chroma along the ink's direction:
``s = d · BGR`` with ``d`` a unit vector whose components sum to zero. Adding
grey to a pixel (glare, a white veil, an offset) leaves ``s`` unchanged, a gain
scales it, and ``d`` is chosen orthogonal to the UV LEDs' violet cast whenever the
cast has a component along the ink.

Detection is local and gain-invariant (docs/detection.md): a marker is a peak of
the score, smoothed at the marker's size, that stands ``Z_FOUND`` times the local
noise above the local background, both measured on an annulus a few marker
diameters across around it and only on pixels inside the search mask (the dish's
silhouette). Nothing else in the frame enters a decision: no global threshold, no
ranking against other blobs. Every test is a ratio of two quantities that scale
with the image's gain and ignore its offset, so a gain or an offset changes no
decision.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property

import cv2
import numpy as np

from rig.annotate.centroid import window_geometry, windowed_centroids

DEFAULT_CAST_RGB = (70, 20, 110)  # what cheap 395 nm LEDs do to every surface
DEFAULT_MARKER_RADIUS_MM = 3.0
GLARE_OK = 40.0  # grey level under which surroundings count as unwashed (UV cast, fog)
GLARE_BAD = 150.0  # surroundings whose darkest channel is this high are washed out

# A marker passes three tests, each a ratio that a gain leaves alone: its smoothed peak
# over the smoothed score's spread on the annulus (z), its raw 3x3 peak over the raw spread
# (the "contrast over local noise"; the map with a flat annulus level, the blob
# test with a plane through it), and the hue of its colour step.
Z_FOUND = 2.5
Z_SEED = 3.5  # at the coarse seed search
# What a marker's own evidence must reach. Measured on real-photo crops (bench_labels.py
# --crops): markers 4-9 px across at 5-6x the local noise stand at z >= 4.1 on every
# dish; the texture blobs that pass every other test (gravel or brass under a glare
# spot's flank, where a curved grey ramp looks like added light) at z <= 3.5.
Z_EVIDENCE = 3.75
# ... or, for a marker thinner than the smoothing, its raw peak this many times the raw
# spread: texture blobs on the real-photo crops that pass every other test stand at
# <= 6.8 (benchmarks/bench_labels.py --crops, bare and taped crops, noise, glare, haze,
# JPEG 60-95); the simulated bowl's edge-on rim markers at 6.7-20 (19 of 20 >= 8).
K_RAW_THIN = 8.0
K_RAW_MAP = 3.0
K_RAW = 4.0  # raw peak over the surround's spread: a marker (the criterion is 5)
# The blob's colour step from its surround points this close to the ink's chroma (cos).
# Chroma is two-dimensional, so a hue says little alone: a paler or darker patch on a
# coloured dish can step the same way. What only ink does is glow: add light, most in its
# own strongest channel (green ink over any surface: about 1x to 2x the chroma step).
HUE_COS = 0.6
GLOW_FRAC = 0.85
GLOW_CORE = 0.6  # of the blob's own peak score: its core, where hue and glow are judged
CHROMA_FRAC = 0.4  # the chroma step is at least this fraction of the grey step (JPEG keeps
# a small marker's luma and halves its chroma: a 3 px one is at about 0.6)
# Noise floors in score units (grey levels along the ink's direction). 8-bit JPEG flattens
# dark, smooth surfaces to fewer levels than their real noise: below these, a surround's
# measured spread says nothing, and a flat patch must not make any speck a marker.
NOISE_FLOOR = 1.0  # of the smoothed score
SPREAD_FLOOR = 2.0  # of the raw score
CLIP_LEVEL = 250  # a channel at or above this is clipped: no evidence


def _chroma(rgb: Sequence[float] | np.ndarray) -> np.ndarray:
    v = np.asarray(rgb, np.float64)
    return v - v.mean()


@dataclass(frozen=True)
class ColourModel:
    """How ink looks under UV, in RGB. `direction_bgr()` is what the detector uses."""

    ink_rgb: tuple[float, float, float]
    cast_rgb: tuple[float, float, float] = DEFAULT_CAST_RGB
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
        return self._direction.copy()

    @cached_property  # asked for several times per frame; the model never changes
    def _direction(self) -> np.ndarray:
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

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["direction_rgb"] = [round(float(x), 5) for x in self.direction_rgb()]
        d["full_score"] = round(self.full_score(), 3)
        return d


@dataclass(frozen=True)
class Marker:
    x: float  # sub-pixel centroid, full-resolution image pixels
    y: float
    area: int  # pixels of the blob
    mass: float  # summed score above background: size-and-brightness cue (index markers ~2x)
    peak: float  # highest score above the local background
    major_px: float  # major axis (2 sigma of the weighted second moments)
    minor_px: float
    confidence: float  # 0..1
    glare: float = 0.0  # grey level added around the blob (min channel of its surroundings)
    z: float = 0.0  # smoothed peak over local noise (the detection statistic)

    def xy(self) -> tuple[float, float]:
        return (self.x, self.y)

    # dataclasses.replace costs several constructor calls: these two are made for every
    # blob of every crop
    def moved(self, x: float, y: float) -> Marker:
        """The same marker at (x, y)."""
        return Marker(
            x=x, y=y, area=self.area, mass=self.mass, peak=self.peak,
            major_px=self.major_px, minor_px=self.minor_px, confidence=self.confidence,
            glare=self.glare, z=self.z,
        )  # fmt: skip

    def judged(self, confidence: float, z: float) -> Marker:
        """The same marker with its peak's statistic and the confidence it gives."""
        return Marker(
            x=self.x, y=self.y, area=self.area, mass=self.mass, peak=self.peak,
            major_px=self.major_px, minor_px=self.minor_px, confidence=confidence,
            glare=self.glare, z=z,
        )  # fmt: skip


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

    def radius(self) -> float:
        return math.sqrt(max(1.0, self.expected_area) / math.pi)

    def scaled(self, f: float) -> MarkerLimits:
        """The same limits in an image 1/f the size."""
        k = f * f
        return MarkerLimits(max(1.0, self.min_area / k), self.max_area / k, self.expected_area / k)


def default_radius(width: int) -> float:
    """Marker radius assumed without limits: a 3 mm marker as the rig usually sees it
    (about 3.8 px at 1280 wide). Callers that know the camera height pass limits."""
    return max(1.5, 0.003 * width)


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
    """Downsampling for the seed search: markers stay >= ~1.5 px across."""
    return 4 if width >= 1200 else 2 if width >= 560 else 1


# --- the local statistic -------------------------------------------------------------------


@dataclass(frozen=True)
class LocalMaps:
    """Per pixel: the score, its smoothed version, the local background and noise of the
    smoothed score (annulus around the pixel, mask pixels only), and z."""

    s: np.ndarray
    f: np.ndarray
    bg: np.ndarray
    noise: np.ndarray
    z: np.ndarray
    inner: int  # annulus radii (pixels, square windows)
    outer: int
    radius: float = 0.0  # the expected marker radius the maps were made for (pixels)


def _radii(radius_px: float) -> tuple[float, int, int]:
    """Smoothing sigma, and the annulus (inner, outer half-sides) for a marker radius."""
    sg = max(0.6, 0.5 * radius_px)
    inner = int(math.ceil(1.5 * radius_px + 1.5 * sg))
    outer = inner + max(3, int(math.ceil(2.5 * radius_px)))
    return sg, inner, outer


def influence_radius(radius_px: float) -> int:
    """How far (pixels, max-norm) a pixel can be from a marker and still change whether it
    is found or where: twice the annulus (the noise is a mean of deviations from each
    pixel's own background), the smoothing kernel (4 sigma), the peak test's 3x3."""
    sg, _, outer = _radii(radius_px)
    return 2 * outer + int(math.ceil(4 * sg)) + 2  # the noise: deviations from their own bg


def _box(a: np.ndarray, r: int) -> np.ndarray:
    return cv2.boxFilter(
        a, cv2.CV_32F, (2 * r + 1, 2 * r + 1), normalize=False, borderType=cv2.BORDER_CONSTANT
    )


def _annulus(a: np.ndarray, inner: int, outer: int) -> np.ndarray:
    return _box(a, outer) - _box(a, inner)


def _clipped(img_bgr: np.ndarray, model: ColourModel) -> np.ndarray:
    """Where a channel the ink lacks (negative in the score's direction) is clipped. Most
    frames have no such pixel: each channel's maximum says so before any mask is made."""
    d = model.direction_bgr()
    lacking = [c for c in range(3) if d[c] < 0]
    planes = cv2.split(img_bgr)
    clipped = np.zeros(img_bgr.shape[:2], bool)
    for c in lacking:
        if cv2.minMaxLoc(planes[c])[1] >= CLIP_LEVEL:
            clipped |= planes[c] >= CLIP_LEVEL
    return clipped


def local_maps(
    img_bgr: np.ndarray, model: ColourModel, radius_px: float, mask: np.ndarray | None = None
) -> LocalMaps:
    """The detection statistic over an image (or a crop of one), `radius_px` the expected
    marker radius in its pixels. Outside `mask` (uint8, nonzero = searchable) pixels
    neither count as background nor as noise, and z is 0."""
    s = score_image(img_bgr, model)
    sg, inner, outer = _radii(radius_px)
    m = np.ones(s.shape, np.float32) if mask is None else (mask > 0).astype(np.float32)
    if mask is None:
        f = cv2.GaussianBlur(s, (0, 0), sg)
    else:  # normalised convolution: pixels outside the mask do not enter
        s = s * m
        f = cv2.GaussianBlur(s, (0, 0), sg) / np.maximum(cv2.GaussianBlur(m, (0, 0), sg), 1e-3)
    # a channel the ink lacks that is clipped lifts the score without any ink: no evidence
    clipped = _clipped(img_bgr, model)
    clipped &= m > 0
    # s is already s * m (with a mask; without one m is all ones), and m is 0 or 1, so a
    # second product changes no bit: only a clipped spot, which changes m, needs it again
    sm = s
    if clipped.any():
        # by a JPEG chroma block: its ringing around a clipped spot carries no ink either
        clipped = cv2.dilate(clipped.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
        m = np.where(clipped, 0.0, m).astype(np.float32)
        sm = s * m
    # annulus sums of the mask, f, s and s^2 (mask pixels only), plane by plane: four
    # contiguous single-channel filters cost less than one interleaved four-channel one
    # and its merge, and leave every later product contiguous
    n_ann = _annulus(m, inner, outer)
    inv = 1.0 / np.maximum(n_ann, 1.0)
    bg = _annulus(f * m, inner, outer) * inv
    # the spread of the smoothed score over the same annulus: mean absolute deviation, so
    # that a neighbouring marker in it (a ring of nine) raises it linearly, not squared
    dev = np.abs(f - bg) * m
    noise = 1.25 * _annulus(dev, inner, outer) * inv
    noise = np.maximum(noise, NOISE_FLOOR)
    z = (f - bg) / noise
    # and the raw score's peak (3x3) over the raw spread on the annulus
    bs = _annulus(sm, inner, outer) * inv
    vs = _annulus(sm * s, inner, outer) * inv - bs * bs
    zr = (cv2.dilate(s, np.ones((3, 3), np.uint8)) - bs) / np.maximum(
        np.sqrt(np.maximum(vs, 0.0)), SPREAD_FLOOR
    )
    # a surround cut by the image's or the mask's edge to under half says too little
    full = float((2 * outer + 1) ** 2 - (2 * inner + 1) ** 2)
    off = (m == 0) | (n_ann < 0.5 * full)
    z[off] = 0
    z[zr < K_RAW_MAP] = 0
    return LocalMaps(s, f, bg, noise, z, inner, outer, radius_px)


def _peaks(z: np.ndarray, thr: float) -> list[tuple[int, int, float]]:
    dil = cv2.dilate(z, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero((z >= thr) & (z >= dil))
    vals = z[ys, xs]
    order = np.argsort(-vals)
    return [(int(xs[i]), int(ys[i]), float(vals[i])) for i in order]


def seeds(
    img_bgr: np.ndarray, model: ColourModel, radius_px: float, *, max_seeds: int = 64
) -> list[tuple[float, float, float]]:
    """Where markers may be in a whole (coarse) frame: (x, y, z) at Z_SEED, strongest
    first. Local like the detector, but without a silhouette to confine it."""
    z = _z_above(img_bgr, model, radius_px, Z_SEED)
    return [(float(x), float(y), zv) for x, y, zv in _peaks(z, Z_SEED)[:max_seeds]]


def second_look(
    img_bgr: np.ndarray,
    model: ColourModel,
    radius_px: float,
    finer: np.ndarray,
    *,
    max_seeds: int = 64,
) -> list[tuple[float, float, float]]:
    """The seeds `seeds` leaves out that the finer level (`finer`: the same frame at
    twice the resolution, the pyramid level above) still shows: coarse peaks between
    Z_FOUND (the detector's own threshold) and Z_SEED whose statistic, measured again
    on the finer level around the peak alone, reaches Z_SEED there. (x, y, z) in the
    coarse level's pixels with the coarse z, strongest first.

    A 2x2 mean passes a textured dish's grain, several pixels across, almost whole but
    spreads a marker under ~2 px across at this level: on the red photo dish a marker at
    z 7 on the finer level stands at z 3.1-3.5 here, and without a seed its dish is never
    searched, though the detector finds it."""
    peaks = _peaks(_z_above(img_bgr, model, radius_px, Z_FOUND), Z_FOUND)
    weak = [p for p in peaks if p[2] < Z_SEED][:max_seeds]
    return [
        (float(x), float(y), zv)
        for x, y, zv in weak
        if _finer_z(finer, model, 2.0 * radius_px, 2 * x, 2 * y) >= Z_SEED
    ]


def _finer_z(img_bgr: np.ndarray, model: ColourModel, radius_px: float, x: int, y: int) -> float:
    """The detection statistic's highest value (0 if under Z_SEED) over the finer-level
    pixels of a coarse pixel, whose first is (x, y), and their neighbours: from a crop
    around them that holds every pixel that can change it (influence_radius), so the
    whole frame's value."""
    h, w = img_bgr.shape[:2]
    r = influence_radius(radius_px) + 2
    x0, y0 = max(0, x - r), max(0, y - r)
    crop = img_bgr[y0 : min(h, y + r + 2), x0 : min(w, x + r + 2)]
    z = _z_above(crop, model, radius_px, Z_SEED)  # local_maps' z where it reaches Z_SEED
    cx, cy = x - x0, y - y0
    win = z[max(0, cy - 1) : cy + 3, max(0, cx - 1) : cx + 3]
    return float(win.max()) if win.size else 0.0


def _counts(n: int, r: int) -> np.ndarray:
    """Pixels of [i - r, i + r] inside [0, n) for each i (a box filter of ones, 1-D)."""
    i = np.arange(n)
    return (np.minimum(i + r, n - 1) - np.maximum(i - r, 0) + 1).astype(np.float32)


def _box_at(integ: np.ndarray, ys: np.ndarray, xs: np.ndarray, r: int) -> np.ndarray:
    """Sums over the (2r+1)^2 squares around (ys, xs), cut by the image's edge, from its
    integral image (what _box gives at those pixels, in float64)."""
    h, w = integ.shape[0] - 1, integ.shape[1] - 1
    y0, y1 = np.maximum(ys - r, 0), np.minimum(ys + r + 1, h)
    x0, x1 = np.maximum(xs - r, 0), np.minimum(xs + r + 1, w)
    out: np.ndarray = integ[y1, x1] - integ[y0, x1] - integ[y1, x0] + integ[y0, x0]
    return out


def _z_above(img_bgr: np.ndarray, model: ColourModel, radius_px: float, thr: float) -> np.ndarray:
    """local_maps(img_bgr, model, radius_px).z (no mask) where it is at least `thr`, 0
    elsewhere: the same peaks at `thr` with the same values.

    z = (f - bg) / noise with noise >= NOISE_FLOOR, so z >= thr only where
    f - bg >= thr * NOISE_FLOOR: a few percent of a frame. The background is needed
    everywhere (the noise is the spread of every annulus pixel about its own), the noise
    and the raw-peak test only there, from integral images. Zeroing values under `thr`
    makes no peak at `thr` and unmakes none (each is at least `thr`)."""
    s = score_image(img_bgr, model)
    sg, inner, outer = _radii(radius_px)
    h, w = s.shape
    f = cv2.GaussianBlur(s, (0, 0), sg)
    clipped = _clipped(img_bgr, model)
    if clipped.any():  # as local_maps: no evidence by a JPEG chroma block of a clipped spot
        clipped = cv2.dilate(clipped.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
        m = np.where(clipped, 0.0, 1.0).astype(np.float32)
        n_ann = _annulus(m, inner, outer)
        bg = _annulus(f * m, inner, outer) * (1.0 / np.maximum(n_ann, 1.0))  # local_maps' bits
        sm, on = s * m, m > 0
    else:  # every pixel counts: the annulus' pixel count is its geometry's
        cy, cx = _counts(h, outer), _counts(w, outer)
        iy, ix = _counts(h, inner), _counts(w, inner)
        n_ann = cy[:, None] * cx[None, :] - iy[:, None] * ix[None, :]
        bg = _annulus(f, inner, outer) * (1.0 / np.maximum(n_ann, 1.0))
        sm, on = s, None
    full = float((2 * outer + 1) ** 2 - (2 * inner + 1) ** 2)
    lift = f - bg
    cand = (lift >= thr * NOISE_FLOOR) & (n_ann >= 0.5 * full)
    if on is not None:
        cand &= on
    ys, xs = np.nonzero(cand)
    z = np.zeros(s.shape, np.float32)
    if ys.size == 0:
        return z
    # the integral images over the candidates' bounding box and every pixel within
    # `outer` of it alone (a third of a frame with one dish in it): the same sums
    y0, y1 = max(0, int(ys[0]) - outer), min(h, int(ys[-1]) + outer + 1)
    x0, x1 = max(0, int(xs.min()) - outer), min(w, int(xs.max()) + outer + 1)
    box = (slice(y0, y1), slice(x0, x1))
    sb, smb = s[box], sm[box]
    dev = np.abs(lift[box]) if on is None else np.abs(lift[box]) * m[box]
    integ = cv2.integral(cv2.merge([dev, smb, smb * sb]), sdepth=cv2.CV_64F)
    by, bx = ys - y0, xs - x0
    ann = _box_at(integ, by, bx, outer) - _box_at(integ, by, bx, inner)
    inv = 1.0 / np.maximum(n_ann[ys, xs].astype(np.float64), 1.0)
    noise = np.maximum(1.25 * ann[:, 0] * inv, NOISE_FLOOR)
    zc = lift[ys, xs] / noise
    bs = ann[:, 1] * inv
    vs = ann[:, 2] * inv - bs * bs
    # a candidate's 3x3 lies inside the box (or is cut by the frame's edge alike)
    peak = cv2.dilate(sb, np.ones((3, 3), np.uint8))[by, bx]
    zr = (peak - bs) / np.maximum(np.sqrt(np.maximum(vs, 0.0)), SPREAD_FLOOR)
    zc[zr < K_RAW_MAP] = 0
    z[ys, xs] = np.where(zc >= thr, zc, 0)
    return z


@dataclass(frozen=True)
class _Seen:
    mask: bytes  # the search mask around the peak (where the blob's measure looks)
    marker: Marker | None  # the blob it gave, in the frame's pixels, its statistic aside
    own: np.ndarray | None  # the pixels it claimed, in that window


@dataclass
class BlobMemo:
    """The blobs measured at each peak of one UV frame, for searching the same frame
    again with another mask (the silhouettes of several seed groups around one dish
    mostly overlap). A blob's measure and centroid read the frame and the mask within a
    window around its peak alone: at a peak with the same mask around it, the blob is
    reused instead of measured again, and only what the peak's statistic says (z and
    the confidence, which the maps of the other mask change) is its own. The blob's
    evidence test (_own_evidence) keeps the first search's z: with the same mask around
    the peak, the searches' z differ in their last bits only."""

    seen: dict[tuple[int, int], _Seen] = field(default_factory=dict)
    reused: int = 0


def _patch_half(inner: int) -> int:
    """Half-side of the patch _blob looks at around a peak."""
    return inner + max(2, inner // 3)


def detect_markers(
    img_bgr: np.ndarray,
    model: ColourModel,
    limits: MarkerLimits | None = None,
    *,
    mask: np.ndarray | None = None,
    max_markers: int = 24,
    offset: tuple[int, int] = (0, 0),
    memo: BlobMemo | None = None,
) -> list[Marker]:
    """Every marker in a UV image (BGR uint8, or a crop of one at `offset`), biggest
    (mass) first, positions in the image's pixels. `mask`: where to search (the dish's
    silhouette); None searches everywhere. `memo`: blobs already measured in other
    crops of the same frame (read and added to)."""
    r = limits.radius() if limits is not None else default_radius(img_bgr.shape[1])
    lm = local_maps(img_bgr, model, r, mask)
    hh, ww = lm.s.shape
    d = model.direction_bgr()
    glow_ch = 2 - int(np.argmax(model.ink_rgb))  # BGR index of the ink's strongest channel
    # where the measure and the centroid of a blob at a peak can look
    w_ = _patch_half(lm.inner) + window_geometry(lm.radius, lm.inner)[3] + 1
    blobs: list[Marker | None] = []  # the blobs measured here (None: one reused)
    done: list[Marker | None] = []  # each blob in the frame's pixels, centroid refined
    zs: list[float] = []  # each blob's peak statistic
    record: list[tuple[int, tuple[int, int], bytes, np.ndarray | None]] = []
    claimed = np.zeros((hh, ww), bool)
    # which peaks a memo answers depends on the memo and the mask alone; every other
    # peak's blob is measured at once (a blob reads only the pixels around its peak, so
    # measuring one that an earlier blob then claims changes nothing but the time)
    plan = []
    for px, py, zv in _peaks(lm.z, Z_FOUND)[: 4 * max_markers]:
        key = (px + offset[0], py + offset[1])
        win = (slice(max(0, py - w_), py + w_ + 1), slice(max(0, px - w_), px + w_ + 1))
        mwin = b""
        e = None
        if memo is not None and w_ <= px < ww - w_ and w_ <= py < hh - w_:
            mwin = b"all" if mask is None else (mask[win] > 0).tobytes()
            e = memo.seen.get(key)
            if e is not None and e.mask != mwin:
                e = None
        plan.append((px, py, zv, key, win, mwin, e))
    todo = [(px, py, zv) for px, py, zv, *_, e in plan if e is None]
    measured = iter(_blobs(img_bgr, lm, todo, d, limits, mask, glow_ch))
    for px, py, zv, key, win, mwin, e in plan:
        got = next(measured) if e is None else None
        if claimed[py, px]:
            continue
        if e is not None:
            memo.reused += 1  # type: ignore[union-attr]
            if e.own is not None:
                claimed[win] |= e.own
            if e.marker is not None:
                blobs.append(None)
                done.append(e.marker)
                zs.append(zv)
            continue
        assert got is not None
        m, claim, (y0, y1, x0, x1) = got
        own = None
        if claim is not None:  # the pixels it claimed (all within its window)
            claimed[y0:y1, x0:x1] |= claim
            if mwin:  # for a reuse: in its window's pixels
                own = np.zeros((win[0].stop - win[0].start, win[1].stop - win[1].start), bool)
                own[
                    y0 - win[0].start : y1 - win[0].start, x0 - win[1].start : x1 - win[1].start
                ] = claim
        if mwin:
            record.append((len(blobs) if m is not None else -1, key, mwin, own))
        if m is not None:
            blobs.append(m)
            done.append(None)
            zs.append(zv)
    # every new blob's windowed centroid at once (none decides what is found; each
    # starts from its blob's weighted centroid, which stays where the window fails)
    new = [m for m in blobs if m is not None]
    wins = iter(windowed_centroids(lm.s, mask, [m.xy() for m in new], lm.radius, lm.inner))
    for i, m in enumerate(blobs):
        if m is not None:
            w = next(wins) or m.xy()
            done[i] = m.moved(w[0] + offset[0], w[1] + offset[1])
    if memo is not None:
        for i, key, mwin, own in record:
            memo.seen[key] = _Seen(mwin, done[i] if i >= 0 else None, own)
    found = [_with_evidence(m, z, limits) for m, z in zip(done, zs, strict=True) if m]
    found.sort(key=lambda mk: -mk.mass)
    return found[:max_markers]


def _own_evidence(z: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """Whether a blob's evidence suffices on its own: its smoothed peak at a disc's size
    (z), or, for a marker narrower than the smoothing kernel (a rim marker seen edge-on on
    a bowl's wall: a line 1-2 px wide, whose z the smoothing dilutes to 2.5-3.7), its raw
    peak over the surround's spread."""
    out: np.ndarray = (z >= Z_EVIDENCE) | (raw >= K_RAW_THIN)
    return out


def _plane(x: np.ndarray, y: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane v ~ c0 + c1 x + c2 y and its residuals, from the 3x3 normal
    equations (what lstsq's SVD gives, a tenth of its cost on a few hundred points)."""
    x = x.astype(np.float64)
    y = y.astype(np.float64)
    sx, sy = float(x.sum()), float(y.sum())
    sxy = float(x @ y)
    normal = np.array([[v.size, sx, sy], [sx, float(x @ x), sxy], [sy, sxy, float(y @ y)]])
    rhs = np.array([float(v.sum()), float(x @ v), float(y @ v)])
    try:
        coef = np.linalg.solve(normal, rhs)
    except np.linalg.LinAlgError:  # collinear points (a sliver of mask): the minimum norm
        a = np.stack([np.ones_like(x), x, y], axis=1)
        coef = np.linalg.lstsq(a, v, rcond=None)[0]
    return coef, v - (coef[0] + coef[1] * x + coef[2] * y)


def _std(v: np.ndarray) -> float:
    """np.std(v) of a 1-D float64 array, bit for bit, without its generic machinery."""
    d = v - v.sum() / v.size
    return math.sqrt(float((d * d).sum()) / v.size)


def _with_evidence(m: Marker, zv: float, limits: MarkerLimits | None) -> Marker:
    """The blob with what its peak's statistic says: z and the confidence."""
    conf = zv / (zv + 2 * Z_FOUND)  # 1/3 at the threshold, towards 1 with the evidence
    if limits is not None and limits.expected_area > 0:
        ratio = m.area / limits.expected_area
        if ratio > 4:
            conf *= math.exp(-0.5 * math.log(ratio / 4) ** 2)
        elif ratio < 0.25:
            conf *= ratio / 0.25
    return m.judged(round(conf, 4), round(zv, 2))


_Measure = tuple[Marker | None, np.ndarray | None, tuple[int, int, int, int]]


def _sum2(a: np.ndarray) -> np.ndarray:
    """Each patch's sum over its pixels: (n, h, w) -> (n,), as a.sum() of each patch alone
    (NumPy reduces a contiguous patch's pixels in the same pairwise order)."""
    out: np.ndarray = a.sum(axis=(1, 2))
    return out


def _medians(v: np.ndarray, sel: np.ndarray, n: np.ndarray) -> np.ndarray:
    """median0 of each patch's selected grey levels in float32, per channel: `v` (k, h, w)
    or (k, h, w, c) uint8, `sel` (k, h, w), `n` its count per patch (>= 1). Grey levels
    sort as 16-bit integers (equal levels are alike: any sort gives the same values), the
    unselected after them."""
    k = len(v)
    multi = v.ndim == 4
    w = np.where(sel[..., None] if multi else sel, v, np.uint16(256))
    w = w.reshape(k, -1, v.shape[3]).transpose(0, 2, 1) if multi else w.reshape(k, 1, -1)
    srt = np.sort(w, axis=2)
    rows = np.arange(k)
    lo = srt[rows, :, (n - 1) // 2].astype(np.float32)
    hi = srt[rows, :, n // 2].astype(np.float32)
    out: np.ndarray = np.where((n % 2 == 1)[:, None], lo, (lo + hi) / 2)
    return out if multi else out[:, 0]


@dataclass(frozen=True)
class _Stack:
    """The patches around the peaks, stacked: patch k is (2 R + 1)^2 pixels centred on
    peak k, its pixels off the image padded (in nothing)."""

    R: int  # half-side (_patch_half)
    px: np.ndarray  # (n,) each peak's column, row (int64) and statistic (float64)
    py: np.ndarray
    zv: np.ndarray
    yi: np.ndarray  # (n, P, 1), (n, 1, P): each patch pixel's row, column, clipped to the image
    xi: np.ndarray
    xx_: np.ndarray  # (1, P), (P, 1): offsets from the peak
    yy_: np.ndarray
    valid: np.ndarray  # (n, P, P): in the image
    inside: np.ndarray  # (n, P, P): in the image and in the mask
    box: list[tuple[int, int, int, int]]  # each patch's window (y0, y1, x0, x1), clipped

    def cut(self, a: np.ndarray, k: int | np.integer) -> np.ndarray:
        """Patch k's pixels of a stacked (n, >= P, P) array that lie in the image (its
        window's shape)."""
        y0, y1, x0, x1 = self.box[k]
        gy, gx = y0 - int(self.py[k]) + self.R, x0 - int(self.px[k]) + self.R
        return a[k, gy : gy + y1 - y0, gx : gx + x1 - x0]


@dataclass(frozen=True)
class _Surround:
    """Each blob's score above its surround's plane, and what the raw peak says."""

    c: np.ndarray  # (n, P, P) float32: the score minus the plane, -inf off the image
    cp: np.ndarray  # (n,) the raw peak: c's highest value in the peak's 3x3
    ok: np.ndarray  # (n,) a plane was fitted, and the raw peak stands out on its own


@dataclass(frozen=True)
class _Extent:
    """The pixels each blob claims: connected to its peak above a fraction of it."""

    t: np.ndarray  # (n,) the fraction of the raw peak the blob's pixels stand above
    own: np.ndarray  # (n, P, P) bool
    area: np.ndarray  # (n,)
    ok: np.ndarray


@dataclass(frozen=True)
class _Colour:
    """The colour step of each blob's core from its ring (the pixels 2 px or more off it)."""

    pu: np.ndarray  # (n, P, P, 3) uint8: the patches' pixels
    ring: np.ndarray  # (n, P, P) bool
    nring: np.ndarray  # (n,) ring pixels, at least 1
    ok: np.ndarray  # the ring is large enough, and the step is the ink's glow


@dataclass(frozen=True)
class _Moments:
    """Each blob's weighted centroid and second moments."""

    mass: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    major: np.ndarray
    minor: np.ndarray
    ok: np.ndarray


def _stack(
    lm: LocalMaps, peaks: Sequence[tuple[int, int, float]], mask: np.ndarray | None
) -> _Stack:
    hh, ww = lm.s.shape
    R = _patch_half(lm.inner)
    off = np.arange(-R, R + 1)
    pk = np.array([(p[0], p[1]) for p in peaks], np.int64)
    zv = np.array([p[2] for p in peaks], np.float64)
    px, py = pk[:, 0], pk[:, 1]
    ys, xs = py[:, None] + off[None, :], px[:, None] + off[None, :]
    vy, vx = (ys >= 0) & (ys < hh), (xs >= 0) & (xs < ww)
    yi = np.minimum(np.maximum(ys, 0), hh - 1)[:, :, None]  # np.clip's, less overhead
    xi = np.minimum(np.maximum(xs, 0), ww - 1)[:, None, :]
    valid = vy[:, :, None] & vx[:, None, :]
    inside = valid.copy()
    if mask is not None:
        inside &= mask[yi, xi] > 0
    box = [
        (max(0, int(y) - R), min(hh, int(y) + R + 1), max(0, int(x) - R), min(ww, int(x) + R + 1))
        for x, y in pk
    ]
    return _Stack(R, px, py, zv, yi, xi, off[None, :], off[:, None], valid, inside, box)


def _surround(lm: LocalMaps, st: _Stack) -> _Surround:
    """The surround: a band just outside the annulus' inner edge (mask pixels only), its
    level fitted as a plane so that shading and a halo on a sloped surface do not pull
    the centroid. The band starts where the detection annulus does: inside it, an index
    marker (1.4x the radius) and its blur would be fitted as surround and lose mass.
    Then the raw peak's test: it stands K_RAW times the surround's spread about that
    plane (pixel noise and texture; texture blobs pass the smoothed test, not this one),
    and the blob has evidence of its own (_own_evidence)."""
    n, R = len(st.px), st.R
    xx_, yy_ = st.xx_, st.yy_
    ann = (np.maximum(np.abs(yy_), np.abs(xx_)) >= lm.inner) & st.inside
    cnt = ann.sum(axis=(1, 2))
    sw = lm.s[st.yi, st.xi].astype(np.float64)
    fa = ann.astype(np.float64)
    xf, yf = xx_.astype(np.float64), yy_.astype(np.float64)
    fx, fy, v = fa * xf, fa * yf, fa * sw  # the normal equations' terms (_plane's)
    sx, sy, sxy = _sum2(fx), _sum2(fy), _sum2(fx * yf)
    normal = np.empty((n, 3, 3))
    normal[:, 0, 0] = cnt
    normal[:, 0, 1] = normal[:, 1, 0] = sx
    normal[:, 0, 2] = normal[:, 2, 0] = sy
    normal[:, 1, 1], normal[:, 2, 2] = _sum2(fx * xf), _sum2(fy * yf)
    normal[:, 1, 2] = normal[:, 2, 1] = sxy
    rhs = np.stack([_sum2(v), _sum2(v * xf), _sum2(v * yf)], axis=1)
    ok = cnt >= 8
    coef = np.zeros((n, 3))
    try:
        coef[ok] = np.linalg.solve(normal[ok], rhs[ok][:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # collinear points (a sliver of mask): each alone
        for k in np.flatnonzero(ok):
            iy, ix = np.nonzero(ann[k])
            coef[k] = _plane(xx_[0, ix], yy_[iy, 0], sw[k][iy, ix])[0]
    a0, a1, a2 = coef[:, 0, None, None], coef[:, 1, None, None], coef[:, 2, None, None]
    diff = sw - (a0 + a1 * xx_ + a2 * yy_)
    c = diff.astype(np.float32)
    c[~st.valid] = -np.inf  # outside the image: no pixel
    cp = c[:, R - 1 : R + 2, R - 1 : R + 2].max(axis=(1, 2)).astype(np.float64)
    cn = np.maximum(cnt, 1)
    dev = (diff - (_sum2(diff * fa) / cn)[:, None, None]) * fa  # _std's, on the band
    spread = np.maximum(SPREAD_FLOOR, np.sqrt(_sum2(dev * dev) / cn))
    ok &= ~(cp < K_RAW * spread)
    ok &= _own_evidence(st.zv, cp / spread)
    return _Surround(c, cp, ok)


def _padded(a: np.ndarray) -> np.ndarray:
    """(n, P, P) patches → (n, P + 3, P) uint8, blank rows below each: stacked into one
    image, an even stride and >= 2 blank rows keep each patch's labels and 5x5 dilation
    its own."""
    n, P = a.shape[0], a.shape[2]
    out = np.zeros((n, P + 3, P), np.uint8)
    out[:, :P] = a
    return out


def _extent(st: _Stack, su: _Surround, limits: MarkerLimits | None) -> _Extent:
    """Connected to the peak above a fraction of its own contrast (gain-invariant),
    labelled in one image of the patches stacked with blank rows between them. The
    blob is the component most of the peak's 3x3 is in (the first of a tie)."""
    n, R = len(st.px), st.R
    c, ok = su.c, su.ok
    t = 0.3 * su.cp
    grow = ((c > t.astype(np.float32)[:, None, None]) & st.inside).astype(np.uint8)
    stack = _padded(grow)
    S, P = stack.shape[1:]
    lab = cv2.connectedComponents(stack.reshape(n * S, P), connectivity=8)[1].reshape(n, S, P)
    lab = lab[:, :P]
    sub = lab[:, R - 1 : R + 2, R - 1 : R + 2].reshape(n, 9)
    votes = (sub[:, :, None] == sub[:, None, :]).sum(axis=2) * (sub > 0)
    top = votes.max(axis=1)
    ok = ok & (top > 0)
    pick = np.where(votes == top[:, None], sub, np.iinfo(np.int32).max).min(axis=1)
    own = lab == pick[:, None, None]
    for k in np.flatnonzero(
        ok & (np.where(votes == top[:, None], sub, pick[:, None]) != pick[:, None]).any(axis=1)
    ):
        # two components tie in the peak's 3x3: the first in the patch's own labelling
        y0, _, x0, _ = st.box[k]
        lk = cv2.connectedComponents(st.cut(grow, k), connectivity=8)[1]
        ly, lx = int(st.py[k]) - y0, int(st.px[k]) - x0
        ids = lk[max(0, ly - 1) : ly + 2, max(0, lx - 1) : lx + 2]
        ids = ids[ids > 0]
        own[k] = False
        st.cut(own, k)[...] = lk == int(np.bincount(ids).argmax())
    area = own.sum(axis=(1, 2))
    if limits is not None:
        ok = ok & (limits.min_area <= area) & (area <= limits.max_area)
    return _Extent(t, own, area, ok)


def _colour(
    img: np.ndarray, st: _Stack, su: _Surround, ex: _Extent, d: np.ndarray, glow_ch: int
) -> _Colour:
    """The colour step from the surround points along the ink: texture, shading and
    clipped glare change the score too, but in other hues. Judged where the ink glows
    most (the blob's core): the blob's flanks lean onto whatever raises the score around
    it, on a textured dish its darker grains."""
    n, P = len(st.px), ex.own.shape[2]
    c, own = su.c, ex.own
    pu = img[st.yi, st.xi]
    roi = pu.astype(np.float32)
    grown = cv2.dilate(_padded(own).reshape(n * (P + 3), P), np.ones((5, 5), np.uint8))
    ring = (grown.reshape(n, P + 3, P)[:, :P] == 0) & st.inside
    nring = ring.sum(axis=(1, 2))
    ok = ex.ok & (nring >= 6)
    cmax = np.where(own, c, -np.inf).max(axis=(1, 2)).astype(np.float64)
    core = own & (c >= (GLOW_CORE * cmax).astype(np.float32)[:, None, None])
    ncore = np.maximum(core.sum(axis=(1, 2)), 1)
    # roi[core].mean(axis=0): its sum (whole grey levels: exact) in float32, / in float64
    csum = (roi * core[..., None]).sum(axis=(1, 2))
    mean = (csum.astype(np.float64) / ncore[:, None]).astype(np.float32)
    nr = np.maximum(nring, 1)
    raw = mean - _medians(pu, ring, nr)
    rmean = (raw.sum(axis=1).astype(np.float64) / 3).astype(np.float32)  # raw.mean()
    step = raw - rmean[:, None]
    nstep = np.sqrt(np.matmul(step[:, None, :], step[:, :, None])[:, 0, 0]).astype(np.float64)
    # ink glows: it adds light in its own strongest channel; tape or a paler patch over a
    # coloured dish changes the hue the same way without adding any
    ok &= ~(raw[:, glow_ch].astype(np.float64) < GLOW_FRAC * nstep)
    # and its step is mostly colour, not grey: glare adds grey, and clipping it gives a hue
    ok &= ~(nstep < CHROMA_FRAC * np.abs(rmean.astype(np.float64)))
    along = np.matmul(step.astype(np.float64)[:, None, :], d[:, None])[:, 0, 0]
    ok &= nstep > 0
    ok &= ~(along / np.where(nstep > 0, nstep, 1.0) < HUE_COS)
    return _Colour(pu, ring, nr, ok)


def _moments(st: _Stack, lm: LocalMaps, su: _Surround, ex: _Extent, ok: np.ndarray) -> _Moments:
    """Centroid weights: a continuous function of the score (no threshold decides which
    pixel counts), over a disc the marker's size around the peak and the blob itself."""
    xx_, yy_ = st.xx_, st.yy_
    rad = lm.inner - 1
    near = ((xx_**2 + yy_**2 <= rad * rad) | ex.own) & st.inside
    half = (0.5 * ex.t).astype(np.float32)[:, None, None]
    wgt = np.where(near, np.maximum(su.c - half, 0), 0).astype(np.float64)
    msum = _sum2(wgt)
    ok = ok & (msum > 0)
    ms = np.where(msum > 0, msum, 1.0)
    xx, yy = xx_ + st.px[:, None, None], yy_ + st.py[:, None, None]  # absolute coordinates
    cx = _sum2(wgt * xx) / ms
    cy = _sum2(wgt * yy) / ms
    dx, dy = xx - cx[:, None, None], yy - cy[:, None, None]
    wdx = wgt * dx
    cxx = _sum2(wdx * dx) / ms
    cyy = _sum2(wgt * dy * dy) / ms
    cxy = _sum2(wdx * dy) / ms
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = np.sqrt(np.maximum(0.0, tr * tr / 4 - det))
    l1, l2 = tr / 2 + disc, np.maximum(0.0, tr / 2 - disc)
    return _Moments(msum, cx, cy, 4.0 * np.sqrt(l1), 4.0 * np.sqrt(l2), ok)


def _blobs(
    img: np.ndarray,
    lm: LocalMaps,
    peaks: Sequence[tuple[int, int, float]],
    d: np.ndarray,
    limits: MarkerLimits | None,
    mask: np.ndarray | None,
    glow_ch: int,
) -> list[_Measure]:
    """What the pixels around each peak say, its statistic aside (that is
    _with_evidence's; a peak's z only decides, with the raw peak, whether the blob has
    evidence of its own): for each peak (x, y, z), the blob at its weighted centroid or
    None, the pixels it claims (or None) and the window (y0, y1, x0, x1) they lie in.
    Each reads `img`, `lm.s` and `mask` within _patch_half(lm.inner) of its peak alone.

    Every peak is measured at once, as a stack of patches (_stack): each stage (the
    surround, the extent, the colour, the moments) is NumPy or OpenCV calls over all of
    them, with each patch's values computed as they would be for the patch alone (the
    same operations in the same order and precision)."""
    if len(peaks) == 0:
        return []
    st = _stack(lm, peaks, mask)
    su = _surround(lm, st)
    ex = _extent(st, su, limits)
    co = _colour(img, st, su, ex, d, glow_ch)
    out: list[_Measure] = [(None, None, b) for b in st.box]
    # a washed-out blob is rejected before its (costly) centroid; it has claimed its pixels
    for k in np.flatnonzero(co.ok):
        out[k] = (None, st.cut(ex.own, k).copy(), st.box[k])
    glare = _medians(co.pu.min(axis=3), co.ring, co.nring)
    ok = co.ok & ~(glare >= GLARE_BAD)  # washed out to near clipping: the sensor's hues
    mo = _moments(st, lm, su, ex, ok)
    for k in np.flatnonzero(mo.ok):
        out[k] = (
            Marker(  # at the blob's weighted centroid: detect_markers refines it
                x=float(mo.cx[k]),
                y=float(mo.cy[k]),
                area=int(ex.area[k]),
                mass=float(mo.mass[k]),  # the centroid weights: size and brightness (index ~2x)
                peak=float(su.cp[k]),
                major_px=float(mo.major[k]),
                minor_px=float(mo.minor[k]),
                confidence=0.0,
                glare=float(glare[k]),
            ),
            out[k][1],
            st.box[k],
        )
    return out


# --- calibration --------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    model: ColourModel
    frames: int
    ink_pixels: int  # pixels of the confirmed blobs the ink colour was estimated from
    blobs: int  # confirmed marker blobs used
    blobs_rejected: int  # blobs whose hue lay outside the robust spread of the others
    note: str = ""


def calibrate(
    frames_bgr: Iterable[np.ndarray],
    prior: ColourModel,
    limits: MarkerLimits | Sequence[MarkerLimits | None] | None = None,
) -> Calibration:
    """Refine the colour model from UV frames of a session, from confirmed marker blobs
    only (found by the local detector with the prior, area within `limits`: one for every
    frame, or a sequence with each frame's own; None assumes `default_radius`).

    Each blob gives one vote: the unit chroma of its glowing core (the ink's own colour
    where it glows fully). Haze scales a chroma and glare adds grey, neither turns it, so
    the votes of washed-out markers still point at the ink's hue. The ink's direction is the
    normalised per-channel median of the votes, after dropping votes more than 3 MADs
    of angle away; the cast is the median chroma of the frames (only its direction
    matters). The prior's brightness is kept."""
    votes: list[np.ndarray] = []
    casts: list[np.ndarray] = []
    n_frames = n_pix = 0
    for i, img in enumerate(frames_bgr):
        n_frames += 1
        casts.append(np.median(img[::4, ::4].reshape(-1, 3).astype(np.float64), axis=0)[::-1])
        lim = limits if limits is None or isinstance(limits, MarkerLimits) else limits[i]
        r = lim.radius() if lim is not None else default_radius(img.shape[1])
        for mk in detect_markers(img, prior, lim):
            x, y = int(round(mk.x)), int(round(mk.y))
            rr = int(math.ceil(r))
            y0, y1, x0, x1 = max(0, y - rr), y + rr + 1, max(0, x - rr), x + rr + 1
            core = img[y0:y1, x0:x1].reshape(-1, 3).astype(np.float64)
            sc = core @ prior.direction_bgr()
            top = core[sc >= np.median(sc)]  # the blob's bright half: its glow, not its edge
            step = np.median(top, axis=0)[::-1]  # RGB
            ch = step - step.mean()
            n = float(np.linalg.norm(ch))
            if n > 1e-6:
                votes.append(ch / n)
                n_pix += int(top.shape[0])
    if n_frames == 0:
        return Calibration(
            prior, 0, 0, 0, 0, "no UV frames to calibrate from; kept the catalog model"
        )
    base = np.asarray(prior.ink_rgb, np.float64)
    cast_rgb = tuple(float(round(v, 1)) for v in np.median(np.array(casts), axis=0))
    model = replace(prior, cast_rgb=cast_rgb, source="calibrated")  # type: ignore[arg-type]
    if len(votes) < 3:
        return Calibration(
            model, n_frames, n_pix, len(votes), 0, "too few confirmed markers; kept the ink colour"
        )
    v = np.array(votes)
    med = np.median(v, axis=0)
    med /= max(np.linalg.norm(med), 1e-9)
    ang = np.arccos(np.clip(v @ med, -1, 1))
    mad = float(np.median(np.abs(ang - np.median(ang))))
    keep = ang <= np.median(ang) + 3 * max(mad, 0.02)
    direction = np.median(v[keep], axis=0)
    direction /= max(np.linalg.norm(direction), 1e-9)
    # an ink colour with that chroma, as bright and as saturated as the catalog's
    ink = base.mean() + direction * np.linalg.norm(_chroma(base))
    lo = ink.min()
    if lo < 0:
        ink = ink - lo
    ink_rgb = tuple(float(round(c, 1)) for c in np.clip(ink, 0, 255))
    model = replace(model, ink_rgb=ink_rgb)  # type: ignore[arg-type]
    return Calibration(
        model=model,
        frames=n_frames,
        ink_pixels=n_pix,
        blobs=int(keep.sum()),
        blobs_rejected=int((~keep).sum()),
    )
