"""Where in the whole frame dish-sized circles are: the tracker's acquisition vote."""

from __future__ import annotations

import cv2
import numpy as np


def hough_candidates(
    image: np.ndarray, expected_radius_px: float, count: int
) -> list[tuple[float, float]]:
    """Centres of dish-sized circles by a gradient Hough vote at 1/8 scale: each
    edge pixel votes along its gradient, both ways, at the radii the outline can
    have. Votes are local evidence; the strongest few peaks are checked by the
    ray fit, which decides."""
    s = 8
    h, w = image.shape[:2]
    # every 4th pixel (a contiguous copy: cv2 copies a strided view anyway, slower)
    # averaged 2×2: a third of the cost of averaging all 8×8 (0.2 against 0.65 ms), and
    # the vote is coarse by nature (its peaks are probed and verified by the ray fit)
    if h >= 32 and w >= 32:
        sub, k = np.ascontiguousarray(image[::4, ::4]), s // 4
    else:
        sub, k = image, s
    size = (max(8, sub.shape[1] // k), max(8, sub.shape[0] // k))
    small = cv2.resize(sub, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
    # per pixel, the channel with the largest step gives the direction
    mag2 = gx * gx + gy * gy
    ch = np.argmax(mag2, axis=2)
    ii, jj = np.indices(ch.shape)
    gxm, gym = gx[ii, jj, ch], gy[ii, jj, ch]
    mag = np.sqrt(gxm * gxm + gym * gym)
    ys, xs = np.nonzero(mag > 8 * 6.0)  # Sobel 3×3 gain 8 on the noise floor
    if xs.size == 0:
        return []
    ux, uy = gxm[ys, xs] / mag[ys, xs], gym[ys, xs] / mag[ys, xs]
    r0 = expected_radius_px / s
    hs, ws = small.shape[:2]
    # every radius, both ways along the gradient, in one vote (one bincount, not twelve)
    radii = np.linspace(0.8 * r0, 1.3 * r0, 6, dtype=np.float32)
    reach = np.concatenate([radii, -radii])[:, None]
    fx = xs.astype(np.float32)[None] + reach * ux.astype(np.float32)[None] + 0.5
    fy = ys.astype(np.float32)[None] + reach * uy.astype(np.float32)[None] + 0.5
    ok = (fx >= 0) & (fx < ws) & (fy >= 0) & (fy < hs)
    flat = fy.astype(np.int32) * ws + fx.astype(np.int32)  # rounded: both >= 0 where ok
    acc = np.bincount(flat[ok], minlength=hs * ws).astype(np.float32)
    a = cv2.GaussianBlur(acc.reshape(hs, ws), (0, 0), max(1.0, r0 / 6))
    out: list[tuple[float, float]] = []
    sup = max(2, int(r0 * 0.8))
    for _ in range(count):
        j = int(np.argmax(a))
        if a.flat[j] <= 0:
            break
        yy, xx = divmod(j, ws)
        out.append((xx * s + (s - 1) / 2, yy * s + (s - 1) / 2))
        a[max(0, yy - sup) : yy + sup + 1, max(0, xx - sup) : xx + sup + 1] = 0
    return out
