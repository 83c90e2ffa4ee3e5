"""Exact dedup: compare each pair with the last *kept* pair, never with the previous
one (slow drift would otherwise never cross a threshold).

A pair is kept when
* its markers moved at least ``px`` pixels (or ``mm`` on the platform at this
  camera height) from the last kept pair's, keypoint by keypoint,
* a keypoint appeared or disappeared (``on_visibility``; off by default: marginal rim
  markers flicker, and a flicker is not a new view),
* the rig state changed: camera height by ``height_mm``, tilt by ``tilt_deg``
  (as a vector, so direction counts when tilted),
* or the white frame changed away from the dish: more than ``scene_frac`` of a
  small grey thumbnail, outside discs around both dishes, differs by more than
  ``scene_level`` grey levels (a hand, a new light, a swapped dish).
Otherwise it is dropped as a duplicate of the last kept pair, and says so.

Measured displacements carry sub-pixel error; ``margin_px`` keeps a pair whose
measured motion is within that margin below the threshold, so that every pair
that truly moved by more than the threshold is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DedupConfig:
    px: float = 8.0
    mm: float | None = None  # when set, the threshold is this many mm on the platform
    margin_px: float = 0.5
    height_mm: float = 10.0
    tilt_deg: float = 2.0
    scene_frac: float = 0.01
    scene_level: float = 14.0
    on_visibility: bool = False  # also keep when a keypoint appears or disappears
    enabled: bool = True

    def threshold_px(self, mm_per_px: float | None) -> float:
        if self.mm is not None and mm_per_px:
            return self.mm / mm_per_px
        return self.px


@dataclass
class DedupInput:
    name: str  # how a kept pair is referred to (its image name)
    points: list[tuple[float, float] | None]  # per keypoint index, None when not seen
    camera_height_mm: float | None
    tilt_vec: tuple[float, float] | None  # tilt_deg * (cos dir, sin dir)
    thumb: np.ndarray | None  # small grey white-frame thumbnail (uint8)
    thumb_scale: float  # full-resolution pixels per thumbnail pixel
    dish_radius_px: float
    mm_per_px: float | None = None


@dataclass(frozen=True)
class Decision:
    keep: bool
    reason: str
    duplicate_of: str | None = None
    moved_px: float | None = None


class Deduper:
    def __init__(self, cfg: DedupConfig) -> None:
        self.cfg = cfg
        self.last: DedupInput | None = None

    def reset(self) -> None:
        self.last = None

    def _keep(self, c: DedupInput, reason: str, moved: float | None = None) -> Decision:
        self.last = c
        return Decision(True, reason, None, moved)

    def decide(self, c: DedupInput) -> Decision:
        cfg = self.cfg
        if not cfg.enabled:
            return Decision(True, "dedup off")
        k = self.last
        if k is None:
            return self._keep(c, "first pair")
        thr = cfg.threshold_px(c.mm_per_px)
        moved = 0.0
        appeared = []
        for i, (a, b) in enumerate(zip(c.points, k.points, strict=False)):
            if (a is None) != (b is None):
                appeared.append(i)
            elif a is not None and b is not None:
                moved = max(moved, math.hypot(a[0] - b[0], a[1] - b[1]))
        if moved >= thr - cfg.margin_px:
            return self._keep(c, f"moved {moved:.1f} px", moved)
        if appeared and cfg.on_visibility:
            return self._keep(c, f"keypoints {appeared} appeared or disappeared", moved)
        if c.camera_height_mm is not None and k.camera_height_mm is not None:
            dh = abs(c.camera_height_mm - k.camera_height_mm)
            if dh >= cfg.height_mm:
                return self._keep(c, f"camera height changed {dh:.1f} mm", moved)
        if c.tilt_vec is not None and k.tilt_vec is not None:
            dt = math.hypot(c.tilt_vec[0] - k.tilt_vec[0], c.tilt_vec[1] - k.tilt_vec[1])
            if dt >= cfg.tilt_deg:
                return self._keep(c, f"tilt changed {dt:.1f} deg", moved)
        frac = scene_change(c, k, cfg.scene_level)
        if frac is not None and frac > cfg.scene_frac:
            return self._keep(
                c, f"white frame changed on {100 * frac:.1f}% away from the dish", moved
            )
        return Decision(
            False, f"duplicate: moved {moved:.1f} px < {thr:.1f} px, same rig state", k.name, moved
        )


def scene_change(a: DedupInput, b: DedupInput, level: float) -> float | None:
    """Fraction of thumbnail pixels, outside both dishes, that changed by > level."""
    if a.thumb is None or b.thumb is None or a.thumb.shape != b.thumb.shape:
        return None
    diff = cv2.absdiff(a.thumb, b.thumb)
    mask = np.ones(diff.shape, np.uint8)
    for c in (a, b):
        pts = [p for p in c.points if p is not None]
        if not pts:
            continue
        cx = float(np.mean([p[0] for p in pts])) / c.thumb_scale
        cy = float(np.mean([p[1] for p in pts])) / c.thumb_scale
        r = 1.8 * c.dish_radius_px / c.thumb_scale + 2
        cv2.circle(mask, (int(round(cx)), int(round(cy))), int(math.ceil(r)), 0, -1)
    n = int(mask.sum())
    if n == 0:
        return 0.0
    changed = int(((diff > level) & (mask > 0)).sum())
    return changed / n
