"""Windowed centroids computed together are each what it would be alone, and a lone
marker's is sub-pixel exact on a symmetric blob (to its sampling bias)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.annotate.centroid import windowed_centroids


def _blob_field(rng: np.random.Generator, centres: list[tuple[float, float]], r: float):
    yy, xx = np.mgrid[0:64, 0:96].astype(np.float64)
    s = rng.normal(0, 1.0, yy.shape) + 0.05 * xx - 0.03 * yy  # noise on a sloped floor
    for cx, cy in centres:
        s += 40 * np.exp(-0.5 * ((xx - cx) ** 2 + (yy - cy) ** 2) / r**2)
    return s.astype(np.float32)


@settings(max_examples=25, derandomize=True, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    masked=st.booleans(),
    starts=st.lists(st.tuples(st.floats(-2, 98), st.floats(-2, 66)), min_size=1, max_size=8),
)
def test_together_equals_alone(seed, masked, starts):
    """Markers near the image's edge, outside the mask, failing or not: batching changes
    no result (beyond float summation order)."""
    rng = np.random.default_rng(seed)
    s = _blob_field(rng, [(x + 0.3, y - 0.2) for x, y in starts], 1.9)
    mask = None
    if masked:
        yy, xx = np.mgrid[0:64, 0:96]
        mask = (np.hypot(xx - 48, yy - 32) < 30).astype(np.uint8) * 255
    together = windowed_centroids(s, mask, starts, 1.9, 5)
    alone = [windowed_centroids(s, mask, [p], 1.9, 5)[0] for p in starts]
    for a, b in zip(together, alone, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert abs(a[0] - b[0]) < 1e-9 and abs(a[1] - b[1]) < 1e-9


def test_symmetric_blob_is_found_to_a_few_thousandths():
    yy, xx = np.mgrid[0:40, 0:40].astype(np.float64)
    cx, cy = 19.37, 20.81
    s = (30 * np.exp(-0.5 * ((xx - cx) ** 2 + (yy - cy) ** 2) / 2.0**2) + 5).astype(np.float32)
    (got,) = windowed_centroids(s, None, [(19.0, 21.0)], 2.0, 5)
    assert got is not None
    assert abs(got[0] - cx) < 5e-3 and abs(got[1] - cy) < 5e-3


@settings(max_examples=20, derandomize=True, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    starts=st.lists(st.tuples(st.floats(8, 88), st.floats(8, 56)), min_size=1, max_size=6),
    r=st.floats(1.2, 3.0),
)
def test_extrapolated_steps_end_where_plain_steps_do(seed, starts, r):
    """The window's steps extrapolated to their limit (Aitken's) end at the fixed point
    plain steps reach, within the stopping tolerance of it, for markers apart (where
    blobs overlap, plain steps shrink slowly and stop short of it)."""
    import rig.annotate.centroid as ce

    apart = all(
        np.hypot(a[0] - b[0], a[1] - b[1]) > 6 * r for i, a in enumerate(starts) for b in starts[:i]
    )
    rng = np.random.default_rng(seed)
    s = _blob_field(rng, [(x + 0.4, y - 0.3) for x, y in starts], r)
    got = windowed_centroids(s, None, starts, r, 5)
    saved = ce.AITKEN_RATIO
    try:
        ce.AITKEN_RATIO = -1.0  # no ratio qualifies: plain steps only
        plain = windowed_centroids(s, None, starts, r, 5)
    finally:
        ce.AITKEN_RATIO = saved
    for a, b in zip(got, plain, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None and apart:
            assert abs(a[0] - b[0]) + abs(a[1] - b[1]) < 4 * ce.WINDOW_TOL
