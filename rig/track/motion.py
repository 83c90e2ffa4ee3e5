"""Which dish-sized regions of the frame moved lately: the cue that tells the dish from
a static look-alike (a photograph of the same cup on the table, a second dish that
is not on a robot). The dish moves with its robot; a print does not.

Each white frame is kept as a 1/8-scale grey thumbnail (every 8th pixel: the cue is
coarse by nature, and this costs microseconds); a region "moved" when its mean
absolute change against the thumbnail `span` white frames earlier stands well above
the change of the frame as a whole (its median: sensor noise and JPEG, measured on
the frame itself rather than a fixed threshold; most of a frame is static floor).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

STEP = 8


class MotionHistory:
    def __init__(self, span: int = 6, ratio: float = 3.0, floor: float = 4.0) -> None:
        self.span = span
        self.ratio = ratio  # × the frame's median change
        self.floor = floor  # grey levels added to it
        self._thumbs: deque[np.ndarray] = deque(maxlen=span + 1)
        self._diff: np.ndarray | None = None
        self._level = math.nan

    def push(self, image: np.ndarray) -> None:
        thumb = image[::STEP, ::STEP].sum(axis=2, dtype=np.int16) // 3
        if self._thumbs and self._thumbs[-1].shape != thumb.shape:
            self._thumbs.clear()  # another camera
        self._thumbs.append(thumb)
        self._diff = None

    def _change(self) -> np.ndarray | None:
        if len(self._thumbs) < 2:
            return None
        if self._diff is None:
            self._diff = np.abs(self._thumbs[-1] - self._thumbs[0]).astype(np.float32)
            self._level = float(np.median(self._diff))
        return self._diff

    def moved(self, centre_px: tuple[float, float], radius_px: float) -> bool | None:
        """Whether the disc of `radius_px` (× 1.2: the rim's neighbourhood, which the
        dish enters and leaves) around `centre_px` changed over the last frames; None
        when there is no history yet."""
        diff = self._change()
        if diff is None or not (math.isfinite(centre_px[0]) and math.isfinite(centre_px[1])):
            return None
        h, w = diff.shape
        cx, cy, r = centre_px[0] / STEP, centre_px[1] / STEP, 1.2 * radius_px / STEP
        x0, x1 = max(0, int(cx - r)), min(w, int(cx + r) + 1)
        y0, y1 = max(0, int(cy - r)), min(h, int(cy + r) + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        yy, xx = np.mgrid[y0:y1, x0:x1]
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        if not disc.any():
            return None
        change = float(diff[y0:y1, x0:x1][disc].mean())
        return change > self.ratio * self._level + self.floor
