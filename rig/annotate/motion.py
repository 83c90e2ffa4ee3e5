"""Motion compensation: the UV frame's markers carried to the white frame's time.

The label belongs to the white frame, exposed one frame period before or after
its UV frame; the dish moves 2-7 px in that time at 80 mm/s. The markers are
interpolated in time between the pair's UV frame and a UV frame on the white
frame's other side, or extrapolated from the next UV frame on the same side,
keypoint by keypoint.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rig.annotate.keypoints import Keypoints

Point = tuple[float, float, int]
UvLookup = Callable[[int], tuple[float, Keypoints] | None]

HELPER_SEQS = 3  # how many frames away a helper UV frame may be
HELPER_PERIODS = 2.5  # and how far in time from the frame it helps with


@dataclass(frozen=True)
class Carried:
    points: tuple[Point, ...]  # the keypoints at the white frame's time
    interp: str  # interpolated | extrapolated | none


def find_helper(
    white_seq: int, uv_seq: int, white_t: float, uv_t: float, lookup: UvLookup, period: float
) -> tuple[float, Keypoints] | None:
    """A UV frame on the white frame's other side, else beyond the UV frame."""
    sign = 1 if white_seq > uv_seq else -1
    for s in range(white_seq + sign, white_seq + (HELPER_SEQS + 1) * sign, sign):
        h = lookup(s)
        if h is not None and abs(h[0] - white_t) <= HELPER_PERIODS * period:
            return h
    d = -sign
    for s in range(uv_seq + d, uv_seq + (HELPER_SEQS + 1) * d, d):
        h = lookup(s)
        if h is not None and abs(h[0] - uv_t) <= HELPER_PERIODS * period:
            return h
    return None


def carry(
    kp: Keypoints,
    uv_t: float,
    white_t: float,
    helper: tuple[float, Keypoints] | None,
    period: float,
    radius_px: float,
) -> Carried:
    pts = list(kp.points)
    if helper is None or helper[0] == uv_t:
        return Carried(tuple(pts), "none")
    a = (white_t - uv_t) / (helper[0] - uv_t)
    # a keypoint that jumped further than a dish can move is a different marker
    max_step = max(3.0, 0.35 * radius_px) * max(1.0, abs(helper[0] - uv_t) / period)
    moved_any = False
    for i, ((x, y, v), (hx, hy, hv)) in enumerate(zip(pts, helper[1].points, strict=False)):
        if v > 0 and hv > 0 and math.hypot(hx - x, hy - y) <= max_step:
            pts[i] = (x + a * (hx - x), y + a * (hy - y), v)
            moved_any = True
    if not moved_any:
        return Carried(tuple(pts), "none")
    return Carried(tuple(pts), "interpolated" if 0 <= a <= 1 else "extrapolated")
