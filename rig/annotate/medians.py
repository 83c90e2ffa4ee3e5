"""Medians of small 1-D arrays without np.median's generic machinery.

np.median sorts nothing it need not, but its per-call overhead (axis handling, a NaN
check, a mean of the middle pair) is most of its time on the 50-100 values the outline
fits take it of, several times per frame. The values are np.median's bit for bit.
"""

from __future__ import annotations

import numpy as np


def median0(a: np.ndarray) -> np.ndarray:
    """np.median(a, axis=0) of finite values, bit for bit: the middle order statistics,
    or the mean of the middle two in the array's own float type."""
    n = a.shape[0]
    h = n // 2
    if n % 2:
        return np.partition(a, h, axis=0)[h]
    p = np.partition(a, (h - 1, h), axis=0)
    return (p[h - 1] + p[h]) / 2


def median1d(a: np.ndarray) -> float:
    """np.median(a) of a 1-D array of finite values, bit for bit."""
    if a.size == 0:
        return float(np.median(a))  # NaN, with numpy's warning, as before
    return float(median0(a))
