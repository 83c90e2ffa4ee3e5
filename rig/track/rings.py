"""The dish tracker's ring search, stage by stage (rig.track.dish runs them): rays around
a prior centre, how much each colour step along them looks like the dish's outline (by
colour, or by the floor model), and the closed ring of strongest such edges by dynamic
programming over the rays, snapped to sub-sample peaks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ORDER = 3  # Fourier order of the outline


@dataclass(frozen=True)
class Rays:
    """Ray directions (counter-clockwise, y down) and the outline series' basis on them."""

    cos: np.ndarray
    sin: np.ndarray
    basis: np.ndarray  # (rays, 2·ORDER+1)

    @staticmethod
    def around(n: int) -> Rays:
        theta = np.arange(n) * (2 * math.pi / n)
        ang = theta[:, None] * np.arange(1, ORDER + 1)[None]
        basis = np.hstack([np.ones((n, 1)), np.cos(ang), np.sin(ang)])
        return Rays(np.cos(theta), np.sin(theta), basis)


def guide_radii(outline: np.ndarray, scale: float, n: int) -> np.ndarray:
    """Per ray of `n` from a prior centre, the radius (full-res px) of an earlier
    outline (full-res px) whose box centre is moved onto that centre and which is
    scaled by `scale` about it (the camera's height changed)."""
    ox, oy = outline[:, ::2]  # 120 points: plenty for 48 rays
    x = (ox - 0.5 * (ox.min() + ox.max())) * scale
    y = (oy - 0.5 * (oy.min() + oy.max())) * scale
    ang = np.arctan2(-y, x) % (2 * math.pi)
    order = np.argsort(ang)
    theta = np.arange(n) * (2 * math.pi / n)
    return np.interp(theta, ang[order], np.hypot(x, y)[order], period=2 * math.pi)


def silhouette_weight(prof: np.ndarray, off: int) -> np.ndarray:
    """How much each sample looks like the dish's own outline: dish inside, not dish
    outside. The dish's colour is measured here, at the inner end of the rays (on the
    dish whenever the prior is), and a colour is dish-like when it lies near the
    line through black and that colour at no less than a fifth of its brightness:
    shading scales a dish's colour, it does not change its hue, so the shaded wall
    stays dish-like while green cloth, dark felt and grey-blue bars do not. Edges
    inside the dish (shading bands, the foot ring) then weigh less than its outline,
    and clutter outside it less still."""
    ref = np.median(prof[:, :3].reshape(-1, 3), axis=0)
    norm = float(np.linalg.norm(ref))
    if norm < 20:
        return np.ones(prof.shape[:2], np.float32)
    u = ref / norm
    k = prof @ u  # (rays, samples) brightness along the dish's colour
    perp = np.linalg.norm(prof - k[..., None] * u, axis=2)
    like = np.exp(-((perp / (6 + 0.06 * np.maximum(k, 0))) ** 2)) * (k > 0.2 * norm)
    inside = np.empty_like(like)
    outside = np.empty_like(like)
    inside[:, off:] = like[:, :-off]
    inside[:, :off] = like[:, :1]
    outside[:, :-off] = like[:, off:]
    outside[:, -off:] = like[:, -1:]
    return np.asarray(0.2 + 0.8 * inside * (1 - outside), np.float32)


def floor_weight(
    dist: np.ndarray, known: np.ndarray, off: int, scale: float, fallback: np.ndarray
) -> np.ndarray:
    """The outline is where the floor begins: not floor inside, floor outside. An
    edge with floor on both sides (a rack bar, a print, a rail) or dish on both
    (shading, the foot ring, a dish's own pattern) weighs little, whatever its
    contrast. Where the model has not seen the outer side, `fallback` stays."""
    floor = np.exp(-((dist / scale) ** 2))
    inner = np.empty_like(floor)
    outer = np.empty_like(floor)
    inner[:, off:] = floor[:, :-off]
    inner[:, :off] = floor[:, :1]
    outer[:, :-off] = floor[:, off:]
    outer[:, -off:] = floor[:, -1:]
    k_in = np.empty_like(known)
    k_out = np.empty_like(known)
    k_in[:, off:] = known[:, :-off]
    k_in[:, :off] = known[:, :1]
    k_out[:, :-off] = known[:, off:]
    k_out[:, -off:] = known[:, -1:]
    both = 0.1 + 0.9 * (1 - inner) * outer
    # inside not seen yet (the floor under where the dish has always been): the
    # colour says dish inside, the model says floor outside
    outside_only = fallback * (0.1 + 0.9 * outer)
    w = np.where(k_out > 0.5, np.where(k_in > 0.5, both, outside_only), fallback)
    return w.astype(np.float32)


def ring_path(
    mag: np.ndarray,
    prof: np.ndarray,
    step: float,
    floor: float,
    max_jump: int = 2,
    inside_px: float = 2.0,
    colour_scale: float = 40.0,
) -> np.ndarray:
    """The closed ring of strongest edges around the centre: dynamic programming
    over rays, the radius changing by at most `max_jump` samples between
    neighbouring rays (a smooth outline). Each sample scores its saturating edge
    strength (a few very strong clutter edges cannot outweigh a whole rim), and a
    step between rays costs the colour change just inside the ring: the dish's
    shading varies smoothly around it, while a path hopping onto rack bars or rails
    passes from dish to background inside. Returns per ray the sub-sample radius
    and strength (0: no edge there)."""
    n, m = mag.shape
    score = np.where(mag > floor, mag / (mag + 10 * floor), 0.0)
    back_off = int(round(inside_px / step))
    inside = np.empty_like(prof)
    inside[:, back_off:] = prof[:, : m - back_off]
    inside[:, :back_off] = prof[:, :1]
    extra = n // 4  # go round 1¼ times and keep the last full turn: closes the ring
    total = n + extra
    f = score[0].copy()
    back = np.zeros((total, m), np.int8)
    width = 2 * max_jump + 1
    penalty = 0.02 * np.abs(np.arange(width) - max_jump)
    padded = np.full(m + 2 * max_jump, -1e9)
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)  # a view: sees updates
    # the colour change inside the ring for every step (ray i−1, sample j+k−max_jump) →
    # (ray i, sample j), computed at once: the loop below only adds and compares
    in_pad = np.pad(inside, ((0, 0), (max_jump, max_jump), (0, 0)), mode="edge")
    prev = np.roll(in_pad, 1, axis=0)  # ray i−1 beside ray i
    trans = np.empty((n, m, width), np.float32)
    for k in range(width):
        d = prev[:, k : k + m] - inside
        trans[:, :, k] = np.abs(d).sum(axis=2)
    trans = penalty + 0.5 * np.minimum(1.0, trans / colour_scale)
    cols = np.arange(m)
    for i in range(1, total):
        padded[max_jump : max_jump + m] = f
        win = windows - trans[i % n]  # window k of sample j holds f[j + k - max_jump]
        arg = win.argmax(axis=1)
        f = win[cols, arg] + score[i % n]
        back[i] = arg
    back -= max_jump
    j = int(np.argmax(f))
    idx = np.zeros(total, np.int64)
    for i in range(total - 1, -1, -1):
        idx[i] = j
        j += int(back[i, j])
    path = np.zeros(n, np.int64)
    for i in range(extra, total):
        path[i % n] = idx[i]
    return path


def snap(
    mag: np.ndarray,
    path: np.ndarray,
    radii: np.ndarray,
    step: float,
    floor: float,
    reach: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Per ray, the edge peak within `reach` samples of the path (the path may run
    beside a peak where it bends), refined to sub-sample by a parabola: radius and
    strength (0: no edge there). `radii`: each ray's sample radii, `step` apart."""
    n, m = mag.shape
    rows = np.arange(n)
    win = np.clip(path[:, None] + np.arange(-reach, reach + 1)[None], 0, m - 1)
    jm = np.clip(win[rows, np.argmax(mag[rows[:, None], win], axis=1)], 1, m - 2)
    lo, md, hi = mag[rows, jm - 1], mag[rows, jm], mag[rows, jm + 1]
    den = lo - 2 * md + hi
    delta = np.where(den < -1e-6, 0.5 * (lo - hi) / np.where(den < -1e-6, den, -1.0), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    r = radii[:, 0] + (jm + delta) * step
    s = np.where(md > floor, md, 0.0)
    return r, s
