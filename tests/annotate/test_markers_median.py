"""The blob measurement's median and spread are np.median's and np.std's, bit for bit: a
speed-up must not move a label."""

from __future__ import annotations

import numpy as np
import pytest

from rig.annotate.markers import _std
from rig.annotate.medians import median0


@pytest.mark.parametrize("n", [1, 2, 3, 6, 7, 40, 41, 255, 256])
def test_median0_equals_numpy_median_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(25):
        # what the detector feeds it: float32 pixel values (with ties), per channel and flat
        a = rng.integers(0, 256, (n, 3)).astype(np.float32)
        a[rng.random((n, 3)) < 0.5] += rng.random() * 0.5
        got, want = median0(a), np.median(a, axis=0)
        assert got.dtype == want.dtype
        assert got.tobytes() == want.tobytes()
        flat = a.min(axis=1)
        assert float(median0(flat)) == float(np.median(flat))


@pytest.mark.parametrize("n", [8, 9, 50, 201, 600])
def test_std_equals_numpy_std_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(50):
        # what it gets: residuals of the surround about its plane, float64
        v = rng.normal(rng.uniform(-50, 50), rng.uniform(0.1, 20), n)
        assert _std(v) == float(np.std(v))


def test_median1d_is_np_median_bit_for_bit() -> None:
    from rig.annotate.medians import median1d

    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 8, 9, 71, 72, 73, 150):
        for dt in (np.float32, np.float64):
            for scale in (1.0, 1e3, 1e-3):
                a = (rng.random(n) * scale).astype(dt)
                assert median1d(a) == float(np.median(a))
                t = np.round(a, 1)  # ties
                assert median1d(t) == float(np.median(t))
