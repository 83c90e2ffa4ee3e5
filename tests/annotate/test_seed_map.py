"""The seed search's sparse statistic finds the peaks the full local maps find, with
their values (it skips the noise and raw-peak test where z cannot reach the threshold),
on crops of real photographs with markers, glare and clipping."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from photorig.crops import SURFACES, Crop, render

from rig.annotate.markers import Z_SEED, ColourModel, _peaks, _z_above, local_maps

GREEN = ColourModel.from_catalog((90, 255, 120))


@settings(
    max_examples=40,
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
        x=st.floats(10, 38),
        y=st.floats(10, 38),
        radius=st.floats(0.8, 2.5),
        contrast=st.floats(0.0, 30.0),
        noise=st.sampled_from([0.0, 2.0, 4.0]),
        glare=st.sampled_from([0.0, 250.0]),
    ),
    radius=st.floats(0.7, 2.5),
)
def test_sparse_z_has_the_full_maps_peaks(c, radius):
    img, _ = render(c)
    want = _peaks(local_maps(img, GREEN, radius).z, Z_SEED)
    got = _peaks(_z_above(img, GREEN, radius, Z_SEED), Z_SEED)
    # the same pixels; values to float32 round-off (integral images vs box filters)
    assert sorted(p[:2] for p in got) == sorted(p[:2] for p in want)
    zw = {p[:2]: p[2] for p in want}
    for x, y, z in got:
        assert abs(z - zw[(x, y)]) <= 1e-4 * max(1.0, z)


def test_nothing_to_find_gives_an_empty_map():
    flat = np.full((40, 60, 3), 90, np.uint8)
    assert not _z_above(flat, GREEN, 1.5, Z_SEED).any()


@settings(max_examples=20, derandomize=True, deadline=None)
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(SURFACES),
        pick=st.integers(0, 50),
        size=st.just(48),
        x=st.floats(10, 38),
        y=st.floats(10, 38),
        radius=st.floats(1.0, 2.5),
        contrast=st.floats(8.0, 30.0),
        noise=st.sampled_from([0.0, 2.0]),
        glare=st.sampled_from([0.0, 250.0]),
    ),
    at=st.lists(st.tuples(st.integers(0, 152), st.integers(0, 72)), min_size=1, max_size=3),
    radius=st.floats(0.7, 2.5),
)
def test_sparse_z_of_scattered_ink_in_a_wide_frame(c, at, radius):
    """Ink in a few places of a frame otherwise flat, at its edges and corners or far
    apart: the sparse statistic (measured over the box its candidates span) gives the
    full maps' peaks and values, the box cut by the frame's edge or not."""
    img, _ = render(c)
    frame = np.full((120, 200, 3), img.reshape(-1, 3).mean(axis=0).astype(np.uint8))
    for x, y in at:
        frame[y : y + 48, x : x + 48] = img
    want = _peaks(local_maps(frame, GREEN, radius).z, Z_SEED)
    got = _peaks(_z_above(frame, GREEN, radius, Z_SEED), Z_SEED)
    assert sorted(p[:2] for p in got) == sorted(p[:2] for p in want)
    zw = {p[:2]: p[2] for p in want}
    for x, y, z in got:
        assert abs(z - zw[(x, y)]) <= 1e-4 * max(1.0, z)
