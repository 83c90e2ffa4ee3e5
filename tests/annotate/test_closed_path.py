"""The outline's closed path (rig.annotate.outline._closed_path) against the dynamic
programme it stands for, written out in plain Python: the same path, ties included."""

from __future__ import annotations

import numpy as np
import pytest

from rig.annotate.outline import _closed_path


def _plain(score: np.ndarray, m: int) -> list[int]:
    """Best path over three turns of the rays, moving at most m samples between rays,
    ties to the outermost predecessor and to the first end; the middle turn kept."""
    n_rays, n = score.shape
    ss = np.concatenate([score, score, score]).astype(np.float32)
    acc = [float(v) for v in ss[0]]
    back: list[list[int]] = [[0] * n]
    for i in range(1, len(ss)):
        new, bk = [], []
        for j in range(n):
            lo, hi = max(0, j - m), min(n, j + m + 1)
            best = max(range(lo, hi), key=lambda k: (acc[k], k))  # the last of equals
            bk.append(best)
            new.append(float(np.float32(acc[best]) + ss[i, j]))
        acc, back = new, [*back, bk]
    path = [max(range(n), key=lambda k: (acc[k], -k))]  # the first of equals
    for i in range(len(ss) - 1, 0, -1):
        path.append(back[i][path[-1]])
    path.reverse()
    return path[n_rays : 2 * n_rays]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("m", [2, 3, 6])
def test_closed_path_is_the_plain_dynamic_programme(seed: int, m: int) -> None:
    rng = np.random.default_rng(seed)
    n_rays, n = int(rng.integers(6, 14)), int(rng.integers(3, 30))
    score = rng.normal(size=(n_rays, n))
    if seed % 2:  # coarse levels: many ties between predecessors
        score = np.round(score * 2) / 2
    assert _closed_path(score, m).tolist() == _plain(score, m)
