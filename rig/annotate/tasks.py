"""The work done in parallel: pure functions of one pair's images and the models.

They take base64 JPEG strings exactly as stored in the session and return small
results (markers, keypoints, a box, row profiles, a thumbnail), so they run the
same inline, in threads (OpenCV releases the GIL) or in worker processes.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from rig.annotate.boxes import (
    SILHOUETTE_SUPPORT,
    Box,
    Silhouette,
    TightResult,
    dish_silhouette,
    tight_box,
    track_silhouette,
)
from rig.annotate.fetch import ImageFetch
from rig.annotate.frame_image import FrameImage
from rig.annotate.heap import keep_freed_memory
from rig.annotate.keypoints import K_NINE, Keypoints, RingScale, assign, empty
from rig.annotate.markers import (
    BlobMemo,
    ColourModel,
    Marker,
    MarkerLimits,
    coarse_factor,
    detect_markers,
    pyramid,
    second_look,
    seeds,
)
from rig.annotate.pairing import row_features

THUMB_W = 96


def init_worker() -> None:
    """One OpenCV thread per worker: the pool is the parallelism. Freed arrays stay in
    the worker's heap for the next pair (rig.annotate.heap)."""
    cv2.setNumThreads(1)
    keep_freed_memory()


def decode(b64: bytes | str, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    try:
        data = np.frombuffer(base64.b64decode(b64), np.uint8)
    except (ValueError, TypeError):
        return None
    if data.size == 0:
        return None
    return cv2.imdecode(data, flags)


@dataclass(frozen=True)
class PairJob:
    uv_b64: bytes | str
    white_b64: bytes | str
    width: int  # full resolution expected from the session
    height: int
    colour: ColourModel
    limits: MarkerLimits
    layout: str  # grasp | nine
    k: int  # keypoints per label
    tight: bool
    dish_radius_px: float  # expected, at this frame's camera height (the rim on the floor)
    ring_scale: RingScale | None = None  # plausible nine-marker ring sizes at this frame
    # when set, the payloads are not in the job: fetch() returns (uv, white) (shared
    # memory, or the session file for workers on other machines: rig.annotate.fetch)
    fetch: ImageFetch | None = None
    # the dish predicted from its track (/track/dish centre x, y and radius, full-resolution
    # pixels), where the session has one: the silhouette when the white frame gives none
    track: tuple[float, float, float] | None = None
    # the rim's radius (full-resolution pixels) at the lowest and the highest it can stand
    # at this camera height (boxes.rim_radius_range): the silhouette's size tolerance
    # (boxes.silhouette_bounds); None: a fixed tolerance around dish_radius_px
    rim_radius_px: tuple[float, float] | None = None


@dataclass
class PairOutput:
    error: str = ""
    uv_features: np.ndarray | None = None
    white_features: np.ndarray | None = None
    markers: list[Marker] = field(default_factory=list)
    keypoints: Keypoints | None = None
    tight: TightResult | None = None
    thumb: np.ndarray | None = None
    thumb_scale: float = 1.0
    uv_size: tuple[int, int] = (0, 0)
    white_size: tuple[int, int] = (0, 0)
    silhouette: Silhouette | None = None  # the dish's outline in the white frame, if found


def _core_seeds(
    kp: Keypoints, layout: str
) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(all seen keypoints, those on the dish's flat top: pick ring and grasp)."""
    seeds = [(x, y) for x, y, v in kp.points if v > 0]
    if layout == "nine":
        core = [(x, y) for x, y, v in kp.points[4:] if v > 0]
    else:
        core = [(x, y) for x, y, v in kp.points[-1:] if v > 0]
    return seeds, core or seeds[:1]


def _small_for_rows(levels: list[np.ndarray], max_width: int = 160) -> np.ndarray:
    for im in levels:
        if im.shape[1] <= max_width:
            return im
    return levels[-1]


def _halved_to(img: np.ndarray, max_width: int, levels: int) -> np.ndarray:
    """_small_for_rows(pyramid(img, levels), max_width) without the levels below it."""
    for _ in range(levels):
        if img.shape[1] <= max_width:
            break
        h, w = img.shape[:2]
        if w < 2 or h < 2:
            break
        img = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)
    return img


def white_scale(width: int, dish_radius_px: float) -> int:
    """JPEG decode reduction for the white frame: keep ~40+ px across the dish radius."""
    for f in (4, 2):
        if width // f >= 320 and dish_radius_px / f >= 40:
            return f
    return 1


def uv_scale(width: int) -> int:
    """JPEG decode reduction for the UV frame. The ink score is chroma, which JPEG stores
    at half resolution (4:2:0): a half-size decode loses no marker precision (measured:
    grasp error median 0.09 vs 0.08 px at 1280x720) and saves a third of the decode."""
    return 2 if width >= 1200 else 1


def _rescale(m: Marker, f: int) -> Marker:
    """Marker found in a 1/f decode → full-resolution pixels (pixel centres at integers)."""
    if f == 1:
        return m
    return replace(
        m,
        x=f * m.x + (f - 1) / 2,
        y=f * m.y + (f - 1) / 2,
        area=m.area * f * f,
        mass=m.mass * f * f,
        major_px=m.major_px * f,
        minor_px=m.minor_px * f,
    )


def _clusters(
    pts: list[tuple[float, float, float]], radius: float, max_clusters: int
) -> list[tuple[float, float]]:
    """Seeds grouped by dish: each seed joins the first (strongest) cluster within a dish
    radius of it; a cluster's centre is its members' mean."""
    groups: list[list[tuple[float, float]]] = []
    for x, y, _ in pts:
        for g in groups:
            gx = sum(p[0] for p in g) / len(g)
            gy = sum(p[1] for p in g) / len(g)
            if (x - gx) ** 2 + (y - gy) ** 2 <= (1.2 * radius) ** 2:
                g.append((x, y))
                break
        else:
            if len(groups) < max_clusters:
                groups.append([(x, y)])
    return [(sum(p[0] for p in g) / len(g), sum(p[1] for p in g) / len(g)) for g in groups]


MAX_DISHES = 6  # seed clusters checked for a dish silhouette per frame, strongest first
SILHOUETTE_GROW = 0.1  # of the dish radius, plus 2 px: motion between the white and UV frame,
# and a surround for the rim markers


def _markers_in(
    uv: np.ndarray,
    fu: int,
    job: PairJob,
    sil: Silhouette,
    lim: MarkerLimits,
    memo: BlobMemo | None = None,
) -> list[Marker]:
    """Markers inside one silhouette (UV decoded at 1/fu), full-resolution pixels.
    `memo`: the blobs of this frame measured for other silhouettes."""
    grow = SILHOUETTE_GROW * job.dish_radius_px + 2.0
    pad = (grow + 4 * lim.radius() * fu) / fu
    h, w = uv.shape[:2]
    ext = max(sil.a, sil.b) / fu + pad
    cx, cy = (sil.cx - (fu - 1) / 2) / fu, (sil.cy - (fu - 1) / 2) / fu
    x0, y0 = max(0, int(math.floor(cx - ext))), max(0, int(math.floor(cy - ext)))
    x1, y1 = min(w, int(math.ceil(cx + ext)) + 1), min(h, int(math.ceil(cy + ext)) + 1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return []
    mask = sil.mask((y1 - y0, x1 - x0), fu, (x0, y0), grow)
    found = detect_markers(uv[y0:y1, x0:x1], job.colour, lim, mask=mask, offset=(x0, y0), memo=memo)
    return [_rescale(m, fu) for m in found]


TRACK_AGREE = 0.1  # of the track's radius: a box whose side is farther from its circle's
# is checked against the outline fitted from the track (the rim's circle lies within 0.06
# of the radius of every side of the silhouette's box on the simulated rig, tilt on)


def _off_track(box: Box, track: tuple[float, float, float], full: tuple[int, int]) -> float:
    """The largest distance of a side of `box` from the same side of the track circle's
    box (clipped to the image), in track radii."""
    tx, ty, tr = track
    tb = (max(0.0, tx - tr), max(0.0, ty - tr), min(full[0], tx + tr), min(full[1], ty + tr))
    return max(abs(a - b) for a, b in zip(box, tb, strict=True)) / max(tr, 1e-6)


def _checked_by_track(
    t: TightResult,
    white: np.ndarray,
    scale: float,
    job: PairJob,
    seeds_: list[tuple[float, float]],
    core: list[tuple[float, float]],
    full: tuple[int, int],
) -> TightResult:
    """The tight box checked against the sweep's track of this white frame (/track/dish,
    found by rig.track in the same image, independently of the markers): where a side
    lies more than TRACK_AGREE from the track's circle, the box is made again from the
    outline fitted from the track's circle, and the one nearer the track is kept. A rim
    meeting a rack bar of its own colour leads the markers' outline onto the bar; the
    track, fitted to the rim's circle at the expected size, is not led there."""
    assert job.track is not None and t.box is not None
    off = _off_track(t.box, job.track, full)
    if off <= TRACK_AGREE:
        return t
    sil = track_silhouette(white, scale, job.track, job.dish_radius_px, full, job.rim_radius_px)
    if sil is None or sil.support < SILHOUETTE_SUPPORT:
        return t
    alt = tight_box(white, scale, seeds_, job.dish_radius_px, full, core=core, first=sil.fit)
    if alt.box is not None and _off_track(alt.box, job.track, full) < off:
        return alt
    return t


def _silhouette_score(sil: Silhouette, ms: list[Marker]) -> tuple[int, float, float]:
    """Which seed group's silhouette is the dish: the one holding the most markers, then
    the best supported outline. Not the markers' summed scores: a wrong outline that
    cuts through a rim marker masks part of its surround, which can inflate that
    marker's score above what the dish's true outline, holding every marker, sums to."""
    return (len(ms), sil.support, sum(m.z for m in ms))


_Dish = tuple[tuple[int, float, float], Silhouette, list[Marker]]


def _best_dish(
    pts: list[tuple[float, float, float]],
    uv: np.ndarray,
    fu: int,
    job: PairJob,
    white: np.ndarray,
    scale: float,
    lim: MarkerLimits,
    memo: BlobMemo,
) -> _Dish | None:
    """The best-scoring silhouette with markers in it among the seed groups of `pts`
    (full-resolution seeds, strongest first), with its markers."""
    best: _Dish | None = None
    full = (job.width, job.height)
    full_set = K_NINE if job.layout == "nine" else math.inf
    for c in _clusters(pts, job.dish_radius_px, MAX_DISHES):
        complete = best is not None and len(best[2]) >= full_set
        if complete and best is not None and best[1].contains(c[0], c[1]):
            # a group of seeds inside the outline that holds all of a nine-marker dish's
            # markers is that dish's (one dish's seeds make two or three groups when its
            # strongest is on the rim): its own outline would be the same dish's again
            continue
        sil = dish_silhouette(white, scale, c, job.dish_radius_px, full, job.rim_radius_px)
        if sil is None:
            continue
        if complete and best is not None and sil.support < best[0][1]:
            # less supported than the best so far, it could win only by holding more
            # markers than the dish has: not searched (its markers would be a false one)
            continue
        ms = _markers_in(uv, fu, job, sil, lim, memo)
        score = _silhouette_score(sil, ms)
        if ms and (best is None or score > best[0]):
            best = (score, sil, ms)
    return best


def process_pair(job: PairJob) -> PairOutput:
    out = PairOutput()
    uv_b64, white_b64 = job.uv_b64, job.white_b64
    if job.fetch is not None:
        uv_b64, white_b64 = job.fetch()
    fu = uv_scale(job.width)
    uv_image = FrameImage(uv_b64, job.width, job.height)
    white_image = FrameImage(white_b64, job.width, job.height)
    uv = uv_image.reduced(fu)
    if uv is None:
        out.error = "UV image could not be decoded"
        return out
    out.uv_size = (uv.shape[1] * fu, uv.shape[0] * fu)
    f = coarse_factor(uv.shape[1] * fu) // fu or 1
    levels = pyramid(uv, 3)
    lvl = min(len(levels) - 1, {1: 0, 2: 1, 4: 2, 8: 3}[f])
    coarse = levels[lvl]
    fc = fu * (1 << lvl)  # coarse level: 1/fc of full resolution
    out.uv_features = row_features(uv, small=_small_for_rows(levels))
    lim = job.limits.scaled(fu) if fu > 1 else job.limits
    # the white frame decoded reduced when large: enough for outlines, thumbnails and rows
    ws = white_scale(job.width, job.dish_radius_px)
    white = white_image.reduced(ws)
    if white is None:
        out.error = "white image could not be decoded"
        return out
    scale = job.width / white.shape[1]
    out.white_size = (int(round(white.shape[1] * scale)), int(round(white.shape[0] * scale)))
    full = (job.width, job.height)
    # 1. where ink may be (local seeds over the whole UV frame), 2. the dish's outline in
    # the white frame around each group of seeds, 3. markers inside that outline only
    r_seed = max(0.7, job.limits.radius() / fc)

    def full_res(ps: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        return [(fc * x + (fc - 1) / 2, fc * y + (fc - 1) / 2, z) for x, y, z in ps]

    pts = full_res(seeds(coarse, job.colour, r_seed))
    memo = BlobMemo()  # the silhouettes of one dish's seed groups overlap: measure once
    best = _best_dish(pts, uv, fu, job, white, scale, lim, memo)
    if best is None and job.track is not None:
        sil = track_silhouette(white, scale, job.track, job.dish_radius_px, full, job.rim_radius_px)
        ms = _markers_in(uv, fu, job, sil, lim, memo) if sil is not None else []
        if sil is not None and ms:
            best = (_silhouette_score(sil, ms), sil, ms)
    if best is None and lvl > 0:
        # no dish found: the coarse level may have spread a faint marker the detector
        # would find (markers.second_look); where a dish was found nothing changes
        weak = full_res(second_look(coarse, job.colour, r_seed, levels[lvl - 1]))
        best = _best_dish(weak, uv, fu, job, white, scale, lim, memo)
        pts += weak
    if best is not None:
        out.silhouette = best[1]
        out.markers = best[2]
    out.keypoints = (
        assign(out.markers, job.layout, job.k, job.ring_scale)
        if out.markers
        else empty(job.k, "no marker" if pts else "no ink seen")
    )
    small = _halved_to(white, 160, 3)
    out.white_features = row_features(white, small=small)
    tw = THUMB_W
    th = max(1, int(round(white.shape[0] * tw / white.shape[1])))
    out.thumb = cv2.cvtColor(
        cv2.resize(small, (tw, th), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY
    )
    out.thumb_scale = job.width / tw
    if job.tight and out.keypoints.grasp is not None and out.silhouette is not None:
        seeds_, core = _core_seeds(out.keypoints, job.layout)
        t = tight_box(
            white,
            scale,
            seeds_,
            job.dish_radius_px,
            full,
            core=core,
            first=out.silhouette.fit,
        )
        if job.track is not None and t.box is not None:
            t = _checked_by_track(t, white, scale, job, seeds_, core, full)
        # the box is the dish's outline in the white frame alone: the label stage grows it
        # to the keypoints carried to the white frame's time (labels.choose_box)
        out.tight = t
    return out


def frame_features(b64: bytes | str, width: int) -> tuple[np.ndarray | None, tuple[int, int]]:
    """Row profiles of one frame (for frames without a trusted label), from a reduced
    decode that gives the same rows as row_features on the full image."""
    f = next((k for k in (8, 4, 2) if width // k >= 160), 1)
    img = FrameImage(b64, width, 0).reduced(f)
    if img is None:
        return None, (0, 0)
    return row_features(img), (img.shape[1] * f, img.shape[0] * f)
