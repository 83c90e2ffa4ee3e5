"""Identify and order the markers of one UV frame.

Layouts (see docs/annotation.md):

* ``grasp``: one marker, the grasp point (bottom centre of the upside-down dish).
* ``nine``: kp0..3 on the dish rim, kp4..7 on the rim of the picking area (the
  foot ring, on top of the upside-down dish), kp8 the grasp point at its centre.
  Within each ring the indices go counter-clockwise as seen in the image; kp0 and
  kp4 are index markers with about twice the area of the others, at the same
  azimuth on the dish.

How the nine are found, without any scale or pose given:

1. The grasp point is the marker whose nearest neighbours (the pick ring) sit at
   one common distance and at multiples of 90 degrees around it: the pick ring is
   coplanar with it and concentric, so this holds under any position, tilt and
   rotation (a ring marker as the centre sees neighbours at 1, 1.41, 1.41, 2 x).
2. Markers clearly farther out are the rim ring.
3. Orientation comes from the pick ring's index marker, compared with the grasp
   marker, which lies on the same flat top and so has the same foreshortening: the
   index has about 2x its mass. The rim's wall markers are foreshortened by their
   slope, so their sizes say little; they take their slots from the same azimuth
   as the pick index. Only when the pick index is not seen does the rim's own
   index decide (by the major axis, which foreshortening does not shrink).
4. Slot k = round(angle difference / 90 degrees). Unassigned slots: v = 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rig.annotate.markers import GLARE_OK, Marker

K_NINE = 9
GRASP_INDEX = 8
FLIP_IDX = [0, 3, 2, 1, 4, 7, 6, 5, 8]
KEYPOINT_NAMES = [
    "rim_0_index",
    "rim_1",
    "rim_2",
    "rim_3",
    "pick_0_index",
    "pick_1",
    "pick_2",
    "pick_3",
    "grasp",
]
# 1-based COCO skeleton: the two rings and the spokes from the grasp point to the pick ring
SKELETON = [
    [1, 2],
    [2, 3],
    [3, 4],
    [4, 1],
    [5, 6],
    [6, 7],
    [7, 8],
    [8, 5],
    [9, 5],
    [9, 6],
    [9, 7],
    [9, 8],
]

INDEX_MASS_RATIO = 1.45  # index markers have ~2x the area; normal ones ~1x
INDEX_AXIS_RATIO = 1.22  # ~sqrt(2) in diameter
RING_GAP = 1.45  # rim markers are at least this much farther from the grasp than the pick ring
RIM_MIN, RIM_MAX = 1.5, 4.5  # rim marker distance from the grasp, in pick-ring radii
GHOST_MASS = 0.02  # of the heaviest marker: lighter blobs are JPEG ghosts
RING_ANGLE_TOL = 0.15  # of a quarter turn: pick-ring members are this close to 90 degree steps


@dataclass
class Keypoints:
    """K keypoints (x, y, v) in pixels, v = 2 seen, 0 not labelled (x = y = 0)."""

    points: list[tuple[float, float, int]]
    confidence: list[float]
    oriented: bool = True
    note: str = ""
    extra_markers: int = 0  # blobs that fitted no slot
    source: list[int] = field(default_factory=list)  # index into the markers list, -1 if none

    @property
    def grasp(self) -> tuple[float, float] | None:
        x, y, v = self.points[-1]
        return (x, y) if v > 0 else None

    @property
    def grasp_confidence(self) -> float:
        return self.confidence[-1]

    def visible(self) -> int:
        return sum(1 for p in self.points if p[2] > 0)

    def to_list(self) -> list[list[float]]:
        return [[round(x, 3), round(y, 3), int(v)] for x, y, v in self.points]


def empty(k: int, note: str = "") -> Keypoints:
    return Keypoints([(0.0, 0.0, 0)] * k, [0.0] * k, oriented=False, note=note, source=[-1] * k)


@dataclass(frozen=True)
class RingScale:
    """Plausible sizes in pixels at this frame, from the catalog and the camera height:
    the pick ring's radius and the rim markers' distance from the grasp point."""

    pick_lo: float
    pick_hi: float
    rim_hi: float

    @classmethod
    def from_dish(
        cls, pick_radius_mm: float, rim_radius_mm: float, fx: float, camera_height_mm: float
    ) -> RingScale:
        # the dish top is somewhere between the platform and half way up to the camera
        lo, hi = fx / camera_height_mm, 2.0 * fx / camera_height_mm
        return cls(0.75 * pick_radius_mm * lo, 1.3 * pick_radius_mm * hi, 1.4 * rim_radius_mm * hi)


def assign(
    markers: Sequence[Marker], layout: str, k: int | None = None, scale: RingScale | None = None
) -> Keypoints:
    """Markers of one frame → keypoints in the layout's order.

    k: number of keypoints to emit (9 for pose datasets, also for a grasp-only dish,
    whose grasp point is then kp8; 1 for a plain grasp point)."""
    if layout == "nine":
        return order_nine(markers, scale)
    kk = k or 1
    if not markers:
        return empty(kk, "no marker")
    best = max(
        range(len(markers)), key=lambda i: markers[i].mass * max(markers[i].confidence, 1e-3)
    )
    m = markers[best]
    pts = [(0.0, 0.0, 0)] * (kk - 1) + [(m.x, m.y, 2)]
    conf = [0.0] * (kk - 1) + [m.confidence]
    src = [-1] * (kk - 1) + [best]
    return Keypoints(pts, conf, oriented=True, extra_markers=len(markers) - 1, source=src)


def _angle(dx: float, dy: float) -> float:
    """Counter-clockwise as seen in the image (y down), radians."""
    return math.atan2(-dy, dx)


def _slot(theta: float, ref: float) -> tuple[int, float]:
    """Slot 0..3 counter-clockwise from ref, and how far off the slot's centre (0..0.5)."""
    q = ((theta - ref) / (math.pi / 2)) % 4.0
    k = int(round(q)) % 4
    off = abs(q - round(q))
    return k, off


def _row_medians(a: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Median of each row's first length[i] values (as np.median of them)."""
    rows = np.arange(len(a))
    srt = np.sort(np.where(np.arange(a.shape[1])[None, :] < length[:, None], a, np.inf), axis=1)
    lo, hi = srt[rows, (length - 1) // 2], srt[rows, length // 2]
    out: np.ndarray = np.where(length % 2 == 1, lo, (lo + hi) / 2)
    return out


def grasp_scores(xy: np.ndarray, mass: np.ndarray) -> list[tuple[float, list[int], float]]:
    """How well each marker explains a pick ring around it: (score, ring members, radius)
    for every marker at once (NumPy over the n x n distances, n <= 16).

    The ring of marker i is its nearest neighbour and the next ones (up to 4 in all) in
    order of distance while within 1.3x the nearest: pick-ring members all sit at one
    distance (x cos tilt). The score rewards members in distinct 90-degree slots around
    i, at one distance, with a clear gap to the next marker out (the rim, whose markers
    are at one distance too) and penalises an i heavier than its ring (an index marker)."""
    n = len(xy)
    if n < 2:
        return [(0.0, [], 0.0)] * n
    diff = xy[None, :, :] - xy[:, None, :]  # [i, j] = xy[j] - xy[i]
    d = np.hypot(diff[..., 0], diff[..., 1])
    # neighbours, nearest first (each row sorted as a 1-D argsort of it would be: the same
    # order among equal distances), without the marker itself
    full = np.argsort(d, axis=1)
    rows = np.arange(n)[:, None]
    order = full[full != rows].reshape(n, n - 1)
    ds = d[rows, order]
    r0 = ds[:, 0]
    m = min(4, n - 1)
    # ring length: the nearest, then members while within 1.3x the nearest
    within = ds[:, 1:m] <= (r0 * 1.3)[:, None]
    length = 1 + np.cumprod(within, axis=1).sum(axis=1)
    inring = np.arange(m)[None, :] < length[:, None]
    rs = np.where(inring, ds[:, :m], 0.0)
    radius = _row_medians(ds[:, :m], length)
    mean = rs.sum(axis=1) / length
    dev = np.where(inring, (rs - mean[:, None]) ** 2, 0.0)
    spread = np.sqrt(dev.sum(axis=1) / length) / np.maximum(radius, 1e-6)
    # angular regularity: members at multiples of 90 degrees from the first
    dv = diff[rows, order[:, :m]]
    ang = np.arctan2(-dv[..., 1], dv[..., 0])
    q = ((ang[:, 1:] - ang[:, :1]) / (math.pi / 2)) % 4.0
    rq = np.round(q)
    k = rq.astype(np.int64) % 4
    member = inring[:, 1:]
    reg = np.where(member, np.abs(q - rq), 0.0).sum(axis=1)
    occupied = np.zeros((n, 4), bool)
    occupied[:, 0] = True
    occupied[np.nonzero(member)[0], k[member]] = True
    slots = occupied.sum(axis=1)
    # a ring occupies distinct slots; a far-away marker sees a bunched cluster in one
    score = slots - 4.0 * spread - 2.0 * reg - 0.5 * (length - slots)
    # the next marker out should be clearly farther (the rim), if there is one
    nrest = (n - 1) - length
    first_rest = ds[rows[:, 0], np.minimum(length, n - 2)]
    score = score - np.where((nrest > 0) & (first_rest < RING_GAP * radius), 0.75, 0.0)
    heavy = mass >= INDEX_MASS_RATIO * _row_medians(mass[order[:, :m]], length)
    score = score - np.where(heavy, 1.0, 0.0)  # the grasp marker is never heavier than its ring
    # seen from the grasp point the rim markers (the next 4 out) are at one distance too
    col = np.arange(n - 1)[None, :]
    rim = (col >= length[:, None]) & (col < (length + 4)[:, None])
    nrim = np.maximum(rim.sum(axis=1), 1)
    rd = np.where(rim, ds, 0.0)
    rmean = rd.sum(axis=1) / nrim
    rstd = np.sqrt(np.where(rim, (ds - rmean[:, None]) ** 2, 0.0).sum(axis=1) / nrim)
    score = score - np.where(nrest >= 2, rstd / np.maximum(rmean, 1e-6), 0.0)
    return [
        (float(score[i]), [int(j) for j in order[i, : length[i]]], float(radius[i]))
        if r0[i] > 1e-6
        else (-1.0, [], 0.0)
        for i in range(n)
    ]


def order_nine(markers: Sequence[Marker], scale: RingScale | None = None) -> Keypoints:
    """scale: plausible ring sizes; without it any size goes (tests of pure geometry)."""
    k = K_NINE
    if not markers:
        return empty(k, "no marker")
    # JPEG rings a little chroma around bright markers into ghost blobs of ~1% of their
    # mass; the faintest real marker (a rim sliver seen edge-on) is ~10% of the grasp's
    top = max(m.mass for m in markers)
    ms = [m for m in markers if m.mass >= GHOST_MASS * top][:16]
    xy = np.array([[m.x, m.y] for m in ms], np.float64)
    mass = np.array([m.mass for m in ms], np.float64)
    if len(ms) == 1:
        # which of the nine it is cannot be told: no label rather than a wrong one
        return empty(k, "one marker: cannot tell which of the nine")

    scored = [(sc, i) for i, sc in enumerate(grasp_scores(xy, mass))]
    if scale is not None:
        scored = [(sc, i) for sc, i in scored if sc[1] and scale.pick_lo <= sc[2] <= scale.pick_hi]
        if not scored:
            return empty(k, "no marker has a pick ring of plausible size around it")
    far_cap = scale.rim_hi if scale is not None else math.inf

    def rim_of(g: int, ring: list[int], radius: float) -> list[int]:
        d = np.hypot(xy[:, 0] - xy[g][0], xy[:, 1] - xy[g][1])
        return [
            j
            for j in range(len(ms))
            if j != g and j not in ring and RIM_MIN * radius < d[j] < min(RIM_MAX * radius, far_cap)
        ]

    def fits(g: int, ring: list[int]) -> bool:
        """A real pick ring is concentric and coplanar with the grasp marker: at least two
        of its markers must be seen, at multiples of 90 degrees around it (tilt or not).
        Fewer cannot be told from a rim marker with a neighbour: no label then."""
        if len(ring) < 2:
            return False
        a0 = _angle(*(xy[ring[0]] - xy[g]))
        return max(_slot(_angle(*(xy[j] - xy[g])), a0)[1] for j in ring[1:]) <= RING_ANGLE_TOL

    chosen = next(
        (
            (g, ring, radius)
            for (_, ring, radius), g in sorted(scored, key=lambda t: (-t[0][0], t[1]))
            if fits(g, ring)
        ),
        None,
    )
    if chosen is None:
        return empty(
            k, "the markers seen do not fit the nine-marker layout (fewer than 2 of the pick ring)"
        )
    g, ring, radius = chosen

    gx, gy = xy[g]
    pts: list[tuple[float, float, int]] = [(0.0, 0.0, 0)] * k
    conf = [0.0] * k
    src = [-1] * k
    pts[GRASP_INDEX] = (gx, gy, 2)
    conf[GRASP_INDEX] = ms[g].confidence
    src[GRASP_INDEX] = g

    # rim: farther out than the pick ring, within a plausible dish
    rim = rim_of(g, ring, radius)
    extra = len(ms) - 1 - len(ring) - len(rim)

    # orientation from the pick ring's index marker (same plane as the grasp marker)
    ref: float | None = None
    note = ""
    ratios = {j: mass[j] / max(mass[g], 1e-9) for j in ring}
    if ring and all(ms[j].glare < GLARE_OK for j in [g, *ring]):  # sizes mean nothing under glare
        jbig = max(ring, key=lambda j: ratios[j])
        others = [ratios[j] for j in ring if j != jbig]
        if ratios[jbig] >= INDEX_MASS_RATIO and all(r < ratios[jbig] / 1.25 for r in others):
            ref = _angle(*(xy[jbig] - xy[g]))
    rim_centre = _rim_centre(xy, rim, (gx, gy))
    if ref is None and rim and all(ms[j].glare < GLARE_OK for j in [g, *ring, *rim]):
        # fall back on the rim's own index: the longest major axis, against the grasp marker's
        # (not under glare: a partly washed-out marker's size says nothing)
        axes = {j: ms[j].major_px / max(ms[g].major_px, 1e-6) for j in rim}
        jbig = max(rim, key=lambda j: axes[j])
        others = [axes[j] for j in rim if j != jbig]
        if axes[jbig] >= INDEX_AXIS_RATIO and all(a < axes[jbig] / 1.12 for a in others):
            ref = _angle(xy[jbig][0] - rim_centre[0], xy[jbig][1] - rim_centre[1])
            note = "oriented by the rim index marker"
    if ref is None:
        out = Keypoints(
            pts, conf, oriented=False, note="no index marker seen: ring order unknown", source=src
        )
        out.extra_markers = extra + len(ring) + len(rim)
        return out

    def place(members: list[int], base: int, centre: tuple[float, float]) -> int:
        taken: dict[int, tuple[float, int]] = {}
        for j in members:
            a = _angle(xy[j][0] - centre[0], xy[j][1] - centre[1])
            slot, off = _slot(a, ref)
            # two claim a slot: the heavier, unless it is far off the slot's centre
            if slot not in taken or (
                (mass[j], -off) > (mass[taken[slot][1]], -taken[slot][0]) and off < 0.35
            ):
                taken[slot] = (off, j)
        for slot, (off, j) in taken.items():
            pts[base + slot] = (float(xy[j][0]), float(xy[j][1]), 2)
            # an angle far from its slot's centre is a less certain assignment
            conf[base + slot] = ms[j].confidence * max(0.0, 1.0 - 2.0 * max(0.0, off - 0.25))
            src[base + slot] = j
        return len(members) - len(taken)

    extra += place(ring, 4, (gx, gy))
    extra += place(rim, 0, rim_centre)
    return Keypoints(pts, conf, oriented=True, note=note, extra_markers=extra, source=src)


def _rim_centre(
    xy: np.ndarray, rim: list[int], fallback: tuple[float, float]
) -> tuple[float, float]:
    """Centre of the rim ring: where the diagonals of its four markers cross (exact under
    perspective for a square inscribed in a circle), else the grasp point."""
    if len(rim) != 4:
        return fallback
    c = xy[rim].mean(0)
    order = sorted(rim, key=lambda j: _angle(*(xy[j] - c)))
    p0, p1, p2, p3 = (xy[j] for j in order)
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-9:
        return fallback
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    x = p0 + t * d1
    return (float(x[0]), float(x[1]))
