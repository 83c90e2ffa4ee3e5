"""row_means is OpenCV's own per-row average (REDUCE_AVG to float32), bit for bit, in
each of its strips: the light labels of every recorded session depend on these values."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from rig.lighting.rows import row_means, row_nanmedian


def _opencv_row_average(image: np.ndarray) -> np.ndarray:
    m = cv2.reduce(np.ascontiguousarray(image), 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F)
    return np.ascontiguousarray(m.reshape(image.shape[0], 3).T)


@pytest.mark.parametrize("width", [1, 7, 320, 333, 1280, 1920])
def test_random_images(width: int) -> None:
    img = np.random.default_rng(width).integers(0, 256, (50, width, 3), dtype=np.uint8)
    got = row_means(img, strips=1)[:, :, 0]
    assert got.dtype == np.float32 and got.shape == (3, 50)
    assert np.array_equal(got.view(np.uint32), _opencv_row_average(img).view(np.uint32))


@pytest.mark.parametrize(("width", "step"), [(64, 1), (1280, 61)])
def test_row_sums_over_their_range(width: int, step: int) -> None:
    """Row sums 0 .. 255·width (every one for a narrow image, every 61st at 720p
    width): a row of 255s, one partial value, then 0s; another order in G."""
    sums = np.append(np.arange(0, 255 * width + 1, step), 255 * width)
    full, rest = sums // 255, sums % 255
    k = np.arange(width)
    rows = np.where(k < full[:, None], 255, np.where(k == full[:, None], rest[:, None], 0))
    img = np.repeat(rows.astype(np.uint8)[:, :, None], 3, axis=2)
    img[:, :, 1] = img[:, ::-1, 1]
    got = row_means(img, strips=1)[:, :, 0]
    assert np.array_equal(got.view(np.uint32), _opencv_row_average(img).view(np.uint32))


def test_a_view_of_a_larger_image() -> None:
    big = np.random.default_rng(3).integers(0, 256, (60, 400, 3), dtype=np.uint8)
    view = big[5:45, 17:333]
    assert np.array_equal(row_means(view, strips=1)[:, :, 0], _opencv_row_average(view))


@pytest.mark.parametrize("width", [8, 333, 1280])
def test_each_strip_is_its_own_opencv_average(width: int) -> None:
    img = np.random.default_rng(width + 1).integers(0, 256, (40, width, 3), dtype=np.uint8)
    got = row_means(img, strips=8)
    edges = np.linspace(0, width, 9).round().astype(int)
    assert got.shape == (3, 40, 8)
    for i in range(8):
        want = _opencv_row_average(img[:, edges[i] : edges[i + 1]])
        assert np.array_equal(got[:, :, i].view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("seed", range(6))
def test_row_nanmedian_is_numpys_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 1, (400, 8)).astype(np.float32)
    x[rng.random(x.shape) < 0.3] = np.nan  # any count of NaN per row, all-NaN rows too
    x[:40] = np.round(x[:40] * 2) / 2  # ties
    x[40:60, :4] = np.nan
    x[60:80] = np.nan
    x[80:100] = -0.0
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanmedian(x, axis=1)
    got = row_nanmedian(x)
    assert got.dtype == want.dtype
    assert np.array_equal(got, want, equal_nan=True)
    assert np.array_equal(np.isnan(got), np.isnan(want))
