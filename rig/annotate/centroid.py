"""Windowed centroids of many markers at once (SExtractor's XWIN, with a local plane).

`windowed_centroids` is the iteration docs/detection.md describes for one marker,
run for every marker of a crop together: the same patches, planes and window steps,
each marker stopping where it alone would (its own convergence, its own failure), but
with every NumPy call working on all of them. A crop holds up to a few tens of markers;
one at a time, the per-call overhead of ~15 small array operations per window step was
most of the detector's time.

The window is a continuous function of the position alone, and the weighted quantity
is the score above a fraction of its own windowed peak (so that texture and noise in
the window's flanks do not pull it): a gain scales both, an offset leaves both (the
score's direction sums to zero), so in the continuous case the result is exactly
gain- and offset-equivariant, and no blob outline, integer peak or fixed threshold
enters. 8-bit rounding then moves it by about the rounding noise over the marker's
contrast. The annulus starts at the detection annulus' inner edge (an index marker
and its blur lie inside).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

WINDOW_SIGMA = 0.85  # of the expected marker radius: about a blurred disc's own spread
WINDOW_ITER = 40  # window steps per background fit (each about halves the distance left)
WINDOW_REFITS = 4  # background fits: the plane hardly moves with a sub-pixel shift
WINDOW_TOL = 2e-4  # px
WINDOW_FLOOR = 0.15  # of the windowed peak: the score's part below it carries no weight
RAMP_PX = 1.0  # the background annulus fades in and out over this many pixels
AITKEN_RATIO = 0.8  # successive steps' ratio up to which their limit is extrapolated,
AITKEN_NEAR = 0.05  # px: ... where the last step was this short (near the fixed point, so an
# extrapolation moves a marker by at most 4x that: it cannot walk it off its patch)


def _ramp(d: np.ndarray, edge: float) -> np.ndarray:
    """0 below edge - RAMP_PX/2, 1 above edge + RAMP_PX/2, linear between."""
    v = (d - edge) / RAMP_PX + 0.5
    return np.minimum(np.maximum(v, 0.0, out=v), 1.0, out=v)  # np.clip's values, less overhead


def window_geometry(radius_px: float, inner: int) -> tuple[float, float, float, int]:
    """(window sigma, annulus inner and outer radius, patch half-side) for a marker."""
    sg = max(0.7, WINDOW_SIGMA * radius_px)
    r_in, r_out = float(inner), float(inner + max(3, inner // 2))
    half = int(math.ceil(r_out + RAMP_PX + 2))
    return sg, r_in, r_out, half


def _patches(
    score: np.ndarray, mask: np.ndarray | None, xi: np.ndarray, yi: np.ndarray, half: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each marker's (2 half + 1)^2 patch of the score, float64, with where it counts
    (inside the image and the mask: 1, else 0) and where it lies inside the image."""
    hh, ww = score.shape
    p = 2 * half + 1
    n = xi.size
    sw = np.zeros((n, p, p))
    inside = np.zeros((n, p, p))
    valid = np.zeros((n, p, p), bool)
    for k in range(n):  # per marker, not per pixel: slicing is all there is to it
        x0, y0 = int(xi[k]) - half, int(yi[k]) - half
        cx0, cy0 = max(0, x0), max(0, y0)
        cx1, cy1 = min(ww, x0 + p), min(hh, y0 + p)
        sl = (k, slice(cy0 - y0, cy1 - y0), slice(cx0 - x0, cx1 - x0))
        sw[sl] = score[cy0:cy1, cx0:cx1]
        valid[sl] = True
        inside[sl] = 1.0 if mask is None else mask[cy0:cy1, cx0:cx1] > 0
    return sw, inside, valid


def windowed_centroids(
    score: np.ndarray,
    mask: np.ndarray | None,
    starts: Sequence[tuple[float, float]],
    radius_px: float,
    inner: int,
) -> list[tuple[float, float] | None]:
    """Each marker's centroid from its start (x, y) in `score`'s pixels: the score minus
    a plane fitted to a surrounding annulus, weighted by a Gaussian window, both centred
    on the estimate and iterated to their fixed point. None for a marker whose window's
    mass is not positive, whose annulus is too small or degenerate, or that runs off its
    patch."""
    n = len(starts)
    if n == 0:
        return []
    geom = window_geometry(radius_px, inner)
    half = geom[3]
    x = np.array([s[0] for s in starts], np.float64)
    y = np.array([s[1] for s in starts], np.float64)
    xi, yi = np.round(x).astype(np.int64), np.round(y).astype(np.int64)
    sw, inside, valid = _patches(score, mask, xi, yi, half)
    off = np.arange(-half, half + 1, dtype=np.float64)
    xs = xi[:, None] + off[None, :]  # each patch's absolute pixel coordinates
    ys = yi[:, None] + off[None, :]
    failed = np.zeros(n, bool)
    done = np.zeros(n, bool)
    for _ in range(WINDOW_REFITS):
        fit = np.flatnonzero(~(done | failed))
        if fit.size == 0:
            break
        # only the markers still moving: each marker's arithmetic is its own (every
        # NumPy call here works patch by patch), so leaving the others out changes no bit
        k = slice(None) if fit.size == n else fit
        x0, y0 = x[fit], y[fit]
        nx, ny, bad = _refit(
            sw[k], inside[k], valid[k], xs[k], ys[k], xi[k], yi[k], x0.copy(), y0.copy(), geom
        )
        x[fit], y[fit] = nx, ny
        failed[fit] |= bad
        done[fit] |= ~bad & (np.abs(nx - x0) + np.abs(ny - y0) < WINDOW_TOL)
    return [None if failed[k] else (float(x[k]), float(y[k])) for k in range(n)]


def _refit(
    sw: np.ndarray,
    inside: np.ndarray,
    valid: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    xi: np.ndarray,
    yi: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    geom: tuple[float, float, float, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One background fit of windowed_centroids around each marker's estimate (x, y),
    then the window's steps under it to convergence: (x, y, failed) after them."""
    n = x.size
    sg, r_in, r_out, half = geom
    failed = np.zeros(n, bool)
    # the background plane on the annulus around each current estimate
    dx, dy = xs - x[:, None], ys - y[:, None]
    d = np.hypot(dx[:, None, :], dy[:, :, None])
    wa = _ramp(d, r_in) * (1.0 - _ramp(d, r_out))
    wa *= inside
    # the normal equations' moments, summed along one axis first (the plane's
    # terms are separable: one full-size product instead of six)
    col, row = wa.sum(axis=1), wa.sum(axis=2)  # per column (x), per row (y)
    cnt = col.sum(axis=1)
    failed |= cnt < 8
    wsw = wa * sw
    normal = np.empty((n, 3, 3))
    normal[:, 0, 0] = cnt
    normal[:, 0, 1] = normal[:, 1, 0] = (col * dx).sum(axis=1)
    normal[:, 0, 2] = normal[:, 2, 0] = (row * dy).sum(axis=1)
    normal[:, 1, 1] = (col * dx * dx).sum(axis=1)
    normal[:, 1, 2] = normal[:, 2, 1] = (np.matmul(wa, dx[:, :, None])[:, :, 0] * dy).sum(axis=1)
    normal[:, 2, 2] = (row * dy * dy).sum(axis=1)
    rhs = np.stack(
        [
            wsw.sum(axis=(1, 2)),
            np.matmul(wsw, dx[:, :, None])[:, :, 0].sum(axis=1),
            (wsw.sum(axis=2) * dy).sum(axis=1),
        ],
        axis=1,
    )
    coef = np.zeros((n, 3))
    use = ~failed
    if use.any():
        try:
            coef[use] = np.linalg.solve(normal[use], rhs[use][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # one degenerate annulus: each alone
            for k in np.flatnonzero(use):
                try:
                    coef[k] = np.linalg.solve(normal[k], rhs[k])
                except np.linalg.LinAlgError:
                    failed[k] = True
    a, bx, by = coef[:, 0], coef[:, 1], coef[:, 2]
    # the plane in absolute coordinates, so that the window can move under it
    base = a - bx * x - by * y
    px_, py_ = bx[:, None] * xs, by[:, None] * ys
    plane = base[:, None, None] + px_[:, None, :] + py_[:, :, None]
    c = (sw - plane) * inside
    lim = half - r_out
    # the window's steps, on the markers still stepping (`on`: their indices)
    on = np.flatnonzero(~failed)
    xys = np.stack([xs, ys], axis=1)  # (n, 2, p): both axes' coordinates, for one exp
    if on.size < n:
        c, valid, xys, xi, yi = c[on], valid[on], xys[on], xi[on], yi[on]
    xa, ya = x[on], y[on]
    # the max of the windowed score runs over the image's pixels only (a patch cut by the
    # image's edge has no pixels there, not zeros)
    neg = None if valid.all() else np.where(valid, 0.0, -np.inf)
    # the inputs of the last two window steps (each marker's), for the extrapolation
    before: tuple[np.ndarray, np.ndarray] | None = None
    last: tuple[np.ndarray, np.ndarray] | None = None
    for _ in range(WINDOW_ITER):
        if on.size == 0:
            break
        start = (xa, ya)
        xa, ya, bad, moving = _steps(c, neg, xys, xi, yi, xa, ya, sg, lim)
        # a failed marker's position is never read again: only its failure counts
        x[on], y[on] = xa, ya
        failed[on] |= bad
        keep = ~bad & moving
        before, last = last, start
        if before is not None:
            # three positions of plain steps: the next start is their fixed point's
            # estimate (Aitken's); the stop is still a plain step shorter than WINDOW_TOL
            xa, ya = _extrapolated(before[0], last[0], xa), _extrapolated(before[1], last[1], ya)
            before = last = None
        if not keep.all():
            on, xa, ya = on[keep], xa[keep], ya[keep]
            c, xys, xi, yi = c[keep], xys[keep], xi[keep], yi[keep]
            neg = None if neg is None else neg[keep]
            if last is not None:
                last = (last[0][keep], last[1][keep])
    return x, y, failed


def _extrapolated(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Aitken's estimate of the limit of p0, p1, p2 (successive positions of one
    coordinate under the window's step), where the steps shrink steadily (their ratio
    within AITKEN_RATIO) and are short (AITKEN_NEAR); p2 elsewhere. Near its fixed point
    the step is a contraction (each step a third to two thirds of the one before on the
    README session), so the estimate saves a third of the steps to the tolerance."""
    d1, d2 = p1 - p0, p2 - p1
    ok = (np.abs(d1) > 0) & (np.abs(d2) <= AITKEN_NEAR)
    r = np.where(ok, d2 / np.where(ok, d1, 1.0), 0.0)
    ok &= np.abs(r) <= AITKEN_RATIO
    return np.where(ok, p2 + d2 * r / (1.0 - np.where(ok, r, 0.0)), p2)


def _steps(
    c: np.ndarray,
    neg: np.ndarray | None,
    xys: np.ndarray,
    xi: np.ndarray,
    yi: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    sg: float,
    lim: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One window step of every marker given (`neg`: -inf off the image, None when every
    patch lies inside it): (x, y after it, failed, still moving)."""
    g = np.exp(-0.5 * ((xys - np.stack([x, y], axis=1)[:, :, None]) / sg) ** 2)
    gx, gy = g[:, 0], g[:, 1]
    # texture and noise below a fraction of the windowed peak do not pull it
    # (the windowed peak is continuous in the data and in the position)
    prod = c * gy[:, :, None]
    prod *= gx[:, None, :]
    if neg is not None:
        prod += neg
    top = prod.max(axis=(1, 2))
    cw = np.maximum(c - WINDOW_FLOOR * top[:, None, None], 0.0)
    if neg is not None:
        cw *= neg == 0
    xs, ys = xys[:, 0], xys[:, 1]
    kern = np.empty((x.size, c.shape[1], 2))  # the window along x, and times x
    kern[:, :, 0] = gx
    np.multiply(gx, xs, out=kern[:, :, 1])
    rows = np.matmul(cw, kern)  # per row: the window's sum, and its x moment
    cg = rows[:, :, 0]
    m = (gy * cg).sum(axis=1)
    bad = m <= 0
    msafe = np.where(m > 0, m, 1.0)
    nx = (gy * rows[:, :, 1]).sum(axis=1) / msafe
    ny = ((gy * ys) * cg).sum(axis=1) / msafe
    step = np.abs(nx - x) + np.abs(ny - y)
    bad |= (np.abs(nx - xi) > lim) | (np.abs(ny - yi) > lim)  # walked away from its patch
    return nx, ny, bad, step >= WINDOW_TOL
