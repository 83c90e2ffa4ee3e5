"""grasp_scores (NumPy over all markers at once) against the per-marker loop it replaced,
kept here verbatim as the reference, on random layouts and on real nine-marker rings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.annotate.keypoints import INDEX_MASS_RATIO, RING_GAP, _angle, _slot, grasp_scores


def _reference(i: int, xy: np.ndarray, mass: np.ndarray) -> tuple[float, list[int], float]:
    d = np.hypot(*(xy - xy[i]).T)
    order = [j for j in np.argsort(d) if j != i]
    if not order:
        return 0.0, [], 0.0
    r0 = d[order[0]]
    if r0 <= 1e-6:
        return -1.0, [], 0.0
    ring = [order[0]]
    for j in order[1:4]:
        if d[j] <= r0 * 1.3:
            ring.append(j)
        else:
            break
    rs = d[ring]
    radius = float(np.median(rs))
    spread = float(np.std(rs) / max(radius, 1e-6))
    angles = [_angle(*(xy[j] - xy[i])) for j in ring]
    reg = 0.0
    slots = {0}
    for a in angles[1:]:
        k, off = _slot(a, angles[0])
        reg += off
        slots.add(k)
    score = len(slots) - 4.0 * spread - 2.0 * reg - 0.5 * (len(ring) - len(slots))
    rest = [j for j in order if j not in ring]
    if rest and d[rest[0]] < RING_GAP * radius:
        score -= 0.75
    if mass[i] >= INDEX_MASS_RATIO * float(np.median(mass[ring])):
        score -= 1.0
    if len(rest) >= 2:
        rd = d[rest[:4]]
        score -= float(np.std(rd) / max(float(np.mean(rd)), 1e-6))
    return score, ring, radius


def _ring_layout(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Nine markers of a tilted, rotated dish (two concentric rings and the centre)."""
    c = rng.uniform(100, 1100, 2)
    rot, tilt = rng.uniform(0, 2 * math.pi), rng.uniform(0.7, 1.0)
    pts = [c]
    for r in (rng.uniform(20, 40), rng.uniform(60, 90)):
        for k in range(4):
            a = rot + k * math.pi / 2
            pts.append(c + r * np.array([math.cos(a), tilt * math.sin(a)]))
    xy = np.array(pts) + rng.normal(0, 0.5, (9, 2))
    keep = rng.random(9) > 0.2
    mass = rng.uniform(50, 120, 9)
    mass[[1, 5]] *= 2
    return xy[keep], mass[keep]


@pytest.mark.parametrize("seed", range(6))
def test_equals_the_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for trial in range(150):
        if trial % 3 == 0:
            xy, mass = _ring_layout(rng)
        else:
            n = int(rng.integers(1, 17))
            xy = rng.uniform(0, 300, (n, 2))
            if trial % 7 == 0:  # ties: markers on a grid, and a duplicate
                xy = np.round(xy / 40) * 40
            mass = rng.uniform(10, 200, n)
        got = grasp_scores(xy, mass)
        assert len(got) == len(xy)
        for i, (score, ring, radius) in enumerate(got):
            ref = _reference(i, xy, mass)
            assert ring == [int(j) for j in ref[1]], (seed, trial, i)
            assert score == pytest.approx(ref[0], abs=1e-9), (seed, trial, i)
            assert radius == pytest.approx(ref[2], abs=1e-9), (seed, trial, i)
