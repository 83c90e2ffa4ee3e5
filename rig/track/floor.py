"""What the platform looks like where the dish is not: a background model learned
from the tracker's own windows, so the dish's outline can be told from edges that
belong to the floor (rack bars, rails, prints, a dish-coloured cloth).

The camera moves only along its optical axis (the guide), so the floor seen at
camera height H is the floor seen at a reference height scaled about the principal
point by H_ref / H. The model is kept in those reference coordinates (a mosaic at
the tracker's working resolution), which makes it valid at every camera height.

Each white frame with a trusted fix writes the window's pixels outside the dish
(its outline plus a margin) into the mosaic with an exponential running mean: a
region the dish leaves is learned at once, slow changes (a glare spot wandering,
steam) are followed. Where the dish will move next is inside the window already
(the window reaches half a radius beyond the rim), so the model is usually known
there before the dish covers it.

Comparing a frame with the model tolerates a pixel or two of misregistration (the
recorded camera height lags the moving guide a little, sensor noise, JPEG): the
distance of each pixel's colour to the box spanned by the model's colours in a
3x3 neighbourhood, against a noise scale measured on the floor itself (the median
distance over the pixels last written), not a fixed threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

SPAN = 2.0  # the mosaic spans this many times the frame at the reference height


@dataclass(frozen=True)
class View:
    """How a frame sees the floor: the camera's height over it and its principal point."""

    camera_height_mm: float
    principal_px: tuple[float, float]


@dataclass(frozen=True)
class Window:
    """A tracker window: work pixel (i, j) is full-res (x0 + s·i + (s−1)/2, y0 + ...)."""

    x0: int
    y0: int
    s: int
    width: int  # in work pixels
    height: int


class FloorModel:
    def __init__(self, frame_shape: tuple[int, int], cell_px: int, ref: View, rate: float = 0.3):
        h, w = frame_shape
        self.frame_shape = frame_shape
        self.cell_px = cell_px  # full-res pixels per mosaic cell at the reference height
        self.ref = ref
        self.rate = rate
        self.shape = (int(math.ceil(h * SPAN / cell_px)), int(math.ceil(w * SPAN / cell_px)))
        self.mean = np.zeros((*self.shape, 3), np.float32)
        self.known = np.zeros(self.shape, np.float32)  # 1 where the floor has been seen
        self.noise = math.nan  # median colour distance of the floor to the model

    def _affine(self, view: View, win: Window) -> tuple[float, float, float]:
        """Work pixel (i, j) → mosaic (a·i + bx, a·j + by)."""
        g = view.camera_height_mm / (self.ref.camera_height_mm * self.cell_px)
        ppx, ppy = view.principal_px
        mx0, my0 = self.shape[1] / 2, self.shape[0] / 2
        off = (win.s - 1) / 2
        return win.s * g, (win.x0 + off - ppx) * g + mx0, (win.y0 + off - ppy) * g + my0

    def distance(
        self, view: View, win: Window, px: np.ndarray, py: np.ndarray, colours: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """At window points (px, py) (work pixels) whose frame colours are `colours`
        (..., 3): the colour distance to the floor model (grey levels) and whether
        the model knows the floor there (1.0 / 0.0), both float32 of px's shape."""
        a, bx, by = self._affine(view, win)
        # only the part of the window the points lie in (and the 3x3 neighbourhood's
        # margin): a guided pass's rays cover a ring, not the whole window
        i0 = max(0, int(math.floor(float(px.min()))) - 2)
        j0 = max(0, int(math.floor(float(py.min()))) - 2)
        i1 = min(win.width, int(math.ceil(float(px.max()))) + 3)
        j1 = min(win.height, int(math.ceil(float(py.max()))) + 3)
        if i1 - i0 < 2 or j1 - j0 < 2:
            i0, j0, i1, j1 = 0, 0, win.width, win.height
        m = np.array([[a, 0, bx + a * i0], [0, a, by + a * j0]], np.float64)
        size = (i1 - i0, j1 - j0)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        model = cv2.warpAffine(self.mean, m, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        known = cv2.warpAffine(self.known, m, size, flags=flags, borderValue=0.0)
        k = np.ones((3, 3), np.uint8)
        mx, my = (px - i0).astype(np.float32), (py - j0).astype(np.float32)
        hi = cv2.remap(
            cv2.dilate(model, k), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        lo = cv2.remap(
            cv2.erode(model, k), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        kn = cv2.remap(cv2.erode(known, k), mx, my, cv2.INTER_NEAREST, borderValue=0.0)
        out = np.maximum(colours - hi, 0) + np.maximum(lo - colours, 0)
        dist = np.sqrt((out * out).sum(axis=-1))
        return dist, (kn > 0.99).astype(np.float32)

    def scale(self, fallback: float) -> float:
        """The colour distance that still counts as floor: a few times its noise."""
        return fallback if not math.isfinite(self.noise) else max(fallback, 4.0 * self.noise)

    def update(
        self,
        view: View,
        win: Window,
        work: np.ndarray,
        dish_centre: tuple[float, float],
        exclude_radius: float,
    ) -> None:
        """Write the window's floor into the mosaic: every work pixel farther than
        `exclude_radius` (work pixels) from `dish_centre` (work pixels)."""
        a, bx, by = self._affine(view, win)
        rx0, ry0 = max(0, int(math.floor(bx))), max(0, int(math.floor(by)))
        rx1 = min(self.shape[1], int(math.ceil(bx + a * win.width)))
        ry1 = min(self.shape[0], int(math.ceil(by + a * win.height)))
        if rx1 - rx0 < 2 or ry1 - ry0 < 2:
            return
        # mosaic (rx0 + u, ry0 + v) ← work ((rx0 + u − bx)/a, ...)
        m = np.array([[1 / a, 0, (rx0 - bx) / a], [0, 1 / a, (ry0 - by) / a]], np.float64)
        size = (rx1 - rx0, ry1 - ry0)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        img = cv2.warpAffine(work.astype(np.float32), m, size, flags=flags)
        uu = (np.arange(rx0, rx1, dtype=np.float32) - bx) / a  # work coordinates of the cells
        vv = (np.arange(ry0, ry1, dtype=np.float32) - by) / a
        ok_u = (uu >= 1) & (uu <= win.width - 2)
        ok_v = (vv >= 1) & (vv <= win.height - 2)
        d2 = (uu[None, :] - dish_centre[0]) ** 2 + (vv[:, None] - dish_centre[1]) ** 2
        write = (d2 > exclude_radius**2) & ok_u[None, :] & ok_v[:, None]
        if not write.any():
            return
        mean = self.mean[ry0:ry1, rx0:rx1]  # views: written in place
        seen = self.known[ry0:ry1, rx0:rx1]
        known = seen > 0.5
        # the floor's noise, on a sparse grid of the cells seen before and now
        g = (slice(None, None, 3), slice(None, None, 3))
        both = write[g] & known[g]
        if both.any():
            diff = np.linalg.norm(img[g][both] - mean[g][both], axis=1)
            self.noise = float(np.median(diff))
        rate = np.where(write, np.where(known, np.float32(self.rate), np.float32(1)), 0)
        mean += rate[..., None].astype(np.float32) * (img - mean)
        np.maximum(seen, write.astype(np.float32), out=seen)
