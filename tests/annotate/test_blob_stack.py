"""The candidate blobs of a crop, measured together as one stack of patches, are each
exactly what that blob measures alone: no patch's pixels, labels or dilation reach
another's, in any order, with or without a mask, at the image's edge or not. On
crops of real photographs (tests/photorig) with markers, glare and clipping."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from photorig.crops import SURFACES, Crop, render

from rig.annotate.markers import (
    Z_FOUND,
    ColourModel,
    MarkerLimits,
    _blobs,
    _peaks,
    local_maps,
)

GREEN = ColourModel.from_catalog((90, 255, 120))
GLOW_CH = 2 - int(np.argmax(GREEN.ink_rgb))


def _same(a, b) -> bool:
    (ma, ca, ba), (mb, cb, bb) = a, b
    if ma != mb or ba != bb or (ca is None) != (cb is None):
        return False
    return ca is None or bool(np.array_equal(ca, cb))


@settings(
    max_examples=30,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(SURFACES),
        pick=st.integers(0, 50),
        size=st.sampled_from([48, 80]),
        x=st.floats(3, 45),
        y=st.floats(3, 45),
        radius=st.floats(1.2, 4.0),
        contrast=st.floats(6.0, 30.0),
        noise=st.sampled_from([0.0, 2.0, 4.0]),
        glare=st.sampled_from([0.0, 250.0]),
    ),
    masked=st.booleans(),
    extra=st.lists(st.tuples(st.integers(0, 79), st.integers(0, 79)), max_size=6),
    seed=st.integers(0, 1000),
)
def test_together_equals_alone(c, masked, extra, seed):
    img, _ = render(c)
    h, w = img.shape[:2]
    mask = None
    if masked:
        yy, xx = np.mgrid[0:h, 0:w]
        mask = (np.hypot(xx - w / 2, yy - h / 2) < 0.45 * w).astype(np.uint8) * 255
    lm = local_maps(img, GREEN, c.radius, mask)
    a = math.pi * c.radius**2
    lim = MarkerLimits(0.08 * a, 12 * a + 8 * c.radius, a)
    # the detector's peaks, and pixels anywhere (corners and edges too) taken as peaks
    peaks = _peaks(lm.z, Z_FOUND) + [(x % w, y % h, 4.0) for x, y in extra]
    order = np.random.default_rng(seed).permutation(len(peaks))
    peaks = [peaks[i] for i in order]
    d = GREEN.direction_bgr()
    together = _blobs(img, lm, peaks, d, lim, mask, GLOW_CH)
    alone = [_blobs(img, lm, [p], d, lim, mask, GLOW_CH)[0] for p in peaks]
    assert all(_same(t, s) for t, s in zip(together, alone, strict=True))


def test_nothing_to_measure():
    img = np.full((30, 30, 3), 90, np.uint8)
    lm = local_maps(img, GREEN, 2.0)
    assert _blobs(img, lm, [], GREEN.direction_bgr(), None, None, GLOW_CH) == []
