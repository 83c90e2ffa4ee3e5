"""The seed search (markers.seeds, then markers.second_look where those find no dish:
where annotation looks for a dish, on a coarse level of the UV frame) against the
detector, on small crops of real photographs (tests/photorig): whatever the detector
finds at the issue's 5x criterion is seeded, and a gain or an offset changes no seed.
The crop stands for the finer level (the half-size UV decode), its 2x2 mean for the
coarse one, as rig.annotate.tasks uses them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from hypothesis import assume, example, given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ann_markers import FAST, GREEN, crops, limits
from photorig.crops import Crop, render, render_float

from rig.annotate.markers import (
    K_RAW,
    SPREAD_FLOOR,
    Z_SEED,
    detect_markers,
    pyramid,
    second_look,
    seeds,
)


def frame_seeds(img, radius):
    """The seeds of a crop as the pipeline searches a frame: on the 2x2 mean, then (where
    those find no dish) the second look with the crop itself as the finer level;
    positions in the crop's pixels."""
    coarse = pyramid(img, 1)[1]
    found = seeds(coarse, GREEN, radius / 2) + second_look(coarse, GREEN, radius / 2, img)
    return [(2 * x + 0.5, 2 * y + 0.5, z) for x, y, z in found]


def seeded(ss, x, y, tol):
    return any(math.hypot(sx - x, sy - y) <= tol for sx, sy, _ in ss)


@FAST
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(("cup", "red", "dark-red", "brass", "wood", "gravel")),
        pick=st.integers(0, 50),
        x=st.floats(36, 44),
        y=st.floats(36, 44),
        # 3.5-9 px across at the finer level (the half-size UV decode: the rig's 3 mm
        # markers are about 3.8 px across there), so at least 1.75 on the coarse one
        radius=st.floats(1.75, 4.5),
        contrast=st.floats(5.0, 6.0),
        halo=st.booleans(),
        noise=st.sampled_from([0.0, 1.0, 2.0, 4.0]),
    )
)
# markers found by the detector but not seeded by the coarse level alone (the dish was
# never searched): a 2x2 mean spreads a marker ~2 px across, not the dish's grain
@example(Crop("brass", pick=40, x=38.73, y=40.35, radius=2.09, contrast=6.0))
@example(Crop("gravel", pick=47, x=37.6, y=39.22, radius=1.84, contrast=5.57, halo=True, noise=2))
@example(Crop("gravel", pick=44, x=37.08, y=41.73, radius=2.01, contrast=5.59, noise=2.0))
def test_a_marker_the_detector_finds_is_seeded(c):
    """The seed search must not be stricter than the detector it leads to: a marker the
    detector finds at 5-6x the local noise lies at a seed (within its radius, 2 px at
    least: the coarse level's pixel)."""
    img, contrast = render(c)
    assume(contrast > 0)
    found = detect_markers(img, GREEN, limits(c.radius))
    assume(any(math.hypot(m.x - c.x, m.y - c.y) <= 1.0 for m in found))
    assert seeded(frame_seeds(img, c.radius), c.x, c.y, max(2.0, c.radius)), c


@FAST
@given(
    c=crops,
    gain=st.floats(0.75, 1.33),
    offset=st.floats(-10, 10),
)
def test_gain_and_offset_change_no_seed(c, gain, offset):
    """Issue 8, point 1, on the seed search: where nothing clips and the marker stands
    clear of the fixed noise floors (as the detector's own gain property), the marker is
    seeded at both gains, and no seed clear of the threshold comes or goes."""
    f, _ = render_float(c)
    for g, o in ((1.0, 0.0), (gain, offset)):
        v = f * g + o
        assume(v.min() >= 0.5 and v.max() <= 249)
    img, contrast = render(c)
    img2, _ = render(c, gain, offset)
    assume(contrast * min(1.0, gain) >= 2 * K_RAW * SPREAD_FLOOR)
    a, b = frame_seeds(img, c.radius), frame_seeds(img2, c.radius)
    tol = max(2.0, c.radius)
    assert seeded(a, c.x, c.y, tol) and seeded(b, c.x, c.y, tol), (c, gain, offset, a, b)
    for p, q in ((a, b), (b, a)):
        for x, y, _ in (s for s in p if s[2] >= 2 * Z_SEED):
            assert seeded(q, x, y, 2.0), (c, gain, offset, a, b)
