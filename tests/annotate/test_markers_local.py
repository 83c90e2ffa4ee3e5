"""Properties 1-3 of issue 8 on small crops of real photographs (tests/photorig):
local and gain-invariant detection, confined to a mask, found by its own evidence,
nothing on hidden ink. The figures per scene are in benchmarks/bench_labels.py."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from hypothesis import assume, example, given
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ann_markers import DISH_SURFACES, FAST, GREEN, crops, limits
from photorig.crops import SURFACES, Crop, render, render_float

from rig.annotate.markers import (
    K_RAW,
    SPREAD_FLOOR,
    Z_FOUND,
    detect_markers,
    influence_radius,
)

BARE_SURFACES = SURFACES


def near(found, x, y, tol=1.0):
    ok = [m for m in found if math.hypot(m.x - x, m.y - y) <= tol]
    return ok[0] if ok else None


@FAST
@given(c=crops, gain=st.floats(0.75, 1.33), offset=st.floats(-10, 10))
def test_gain_and_offset_change_no_decision_and_move_no_centroid(c, gain, offset):
    """Where the gain or offset clips nothing (a clipped channel is no longer the light
    that reached it; the detector treats clipping separately)."""
    lim = limits(c.radius)
    f, _ = render_float(c)
    for g, o in ((1.0, 0.0), (gain, offset)):
        v = f * g + o
        assume(v.min() >= 0.5 and v.max() <= 249)
    img, contrast = render(c)
    img2, _ = render(c, gain, offset)
    # above the noise floors (markers.SPREAD_FLOOR: flat 8-bit surfaces have no measurable
    # noise, so there a fixed floor, not the gain, sets the threshold)
    assume(contrast * min(1.0, gain) >= 2 * K_RAW * SPREAD_FLOOR)
    a = detect_markers(img, GREEN, lim)
    b = detect_markers(img2, GREEN, lim)
    ma = near(a, c.x, c.y)
    assert ma is not None, (c, a)
    mb = near(b, c.x, c.y)
    assert mb is not None, (c, gain, offset, b)
    # the centroid's weights are the score itself under a window (exactly equivariant in
    # the continuous case), so only 8-bit rounding moves it: the bound from three
    # times the noise floor up; fainter markers on noise-free texture (rounding is not
    # dithered there) a little more
    shift = math.hypot(ma.x - mb.x, ma.y - mb.y)
    faint = min(contrast, contrast * gain) < 3 * K_RAW * SPREAD_FLOOR
    assert shift <= (0.1 if faint else 0.05), (c, gain, offset, ma, mb)
    # and nothing clear of the threshold appears or disappears (8-bit rounding jitters the
    # statistic of whatever sits right at it)
    for x, y in ((m.x, m.y) for m in a if m.z >= 2 * Z_FOUND):
        assert near(b, x, y, 0.5) is not None
    for x, y in ((m.x, m.y) for m in b if m.z >= 2 * Z_FOUND):
        assert near(a, x, y, 0.5) is not None


@FAST
@given(c=crops, other=st.sampled_from(SURFACES), pick=st.integers(0, 50))
def test_nothing_beyond_the_influence_radius_changes_a_marker(c, other, pick):
    img, _ = render(c)
    lim = limits(c.radius)
    L = influence_radius(lim.radius())
    repl, _ = render(Crop(surface=other, pick=pick, marker=False, noise=c.noise))
    yy, xx = np.mgrid[0 : c.size, 0 : c.size]
    far = np.maximum(np.abs(xx - round(c.x)), np.abs(yy - round(c.y))) > L
    img2 = np.where(far[..., None], repl, img)
    a = near(detect_markers(img, GREEN, lim), c.x, c.y)
    b = near(detect_markers(img2, GREEN, lim), c.x, c.y)
    assert a is not None and b is not None
    assert (a.x, a.y, a.area) == (b.x, b.y, b.area)


@FAST
@given(c=crops, other=st.sampled_from(SURFACES), pick=st.integers(0, 50))
def test_outside_the_mask_changes_nothing_inside(c, other, pick):
    img, _ = render(c)
    lim = limits(c.radius)
    yy, xx = np.mgrid[0 : c.size, 0 : c.size]
    inside = np.hypot(xx - 40, yy - 40) <= 34
    mask = inside.astype(np.uint8) * 255
    repl, _ = render(Crop(surface=other, pick=pick, marker=False, glare=200.0))
    img2 = np.where(inside[..., None], img, repl)
    a = detect_markers(img, GREEN, lim, mask=mask)
    b = detect_markers(img2, GREEN, lim, mask=mask)
    assert [(m.x, m.y, m.area, m.z) for m in a] == [(m.x, m.y, m.area, m.z) for m in b]
    assert near(a, c.x, c.y) is not None
    # a marker outside the mask is never reported
    assert detect_markers(img, GREEN, lim, mask=255 - mask) == [] or all(
        math.hypot(m.x - 40, m.y - 40) > 33
        for m in detect_markers(img, GREEN, lim, mask=255 - mask)
    )


@FAST
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(DISH_SURFACES),
        pick=st.integers(0, 50),
        x=st.floats(36, 44),
        y=st.floats(36, 44),
        radius=st.floats(2.0, 4.5),  # 4-9 px across
        contrast=st.floats(8.0, 12.0),
        halo=st.booleans(),
        noise=st.sampled_from([0.0, 1.0, 2.0, 4.0]),
    )
)
def test_a_marker_eight_times_the_local_noise_is_found_on_every_dish(c):
    """... and within 1 px of its centre (the 5x accuracy is in benchmarks/bench_labels.py
    --crops)."""
    img, contrast = render(c)
    assume(contrast > 0)
    m = near(detect_markers(img, GREEN, limits(c.radius)), c.x, c.y, tol=1.0)
    assert m is not None, (c, contrast)


@FAST
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from((*DISH_SURFACES, "gravel")),
        pick=st.integers(0, 50),
        x=st.floats(36, 44),
        y=st.floats(36, 44),
        radius=st.floats(2.0, 4.5),  # 4-9 px across
        contrast=st.floats(5.0, 6.0),
        halo=st.booleans(),
        noise=st.sampled_from([0.0, 1.0, 2.0, 4.0]),
    )
)
# textured crops the whole-blob glow test missed (its flanks on darker grains)
@example(Crop("gravel", pick=15, x=42.26, y=43.8, radius=3.54, contrast=5.26, halo=True, noise=1))
@example(Crop("gravel", pick=36, x=37.99, y=43.99, radius=2.77, contrast=5.33, noise=2.0))
@example(Crop("gravel", pick=3, x=42.27, y=42.37, radius=4.1, contrast=5.46, halo=True))
@example(Crop("wood", pick=38, x=37.25, y=38.23, radius=3.93, contrast=5.54, halo=True))
def test_a_marker_five_times_the_local_noise_is_found_on_every_dish(c):
    """The issue's criterion, textured stoneware (gravel) included: found on the marker
    (its centroid within the marker's radius; texture as strong as a fifth of the
    marker's contrast pulls it by up to about half a radius)."""
    img, contrast = render(c)
    assume(contrast > 0)
    m = near(detect_markers(img, GREEN, limits(c.radius)), c.x, c.y, tol=max(1.0, c.radius))
    assert m is not None, (c, contrast)


@FAST
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(BARE_SURFACES),
        pick=st.integers(0, 50),
        radius=st.floats(2.0, 4.5),
        tape=st.booleans(),
        marker=st.just(False),
        noise=st.sampled_from([0.0, 1.0, 4.0]),
        glare=st.sampled_from([0.0, 120.0, 250.0]),
        haze=st.sampled_from([0.0, 0.4]),
        jpeg=st.sampled_from([0, 60, 75, 95]),
    )
)
def test_hidden_ink_and_bare_surfaces_give_nothing(c):
    img, _ = render(c)
    assert detect_markers(img, GREEN, limits(c.radius)) == []
