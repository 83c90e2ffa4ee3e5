import math

import numpy as np
import pytest
from ann_synth import CAST_BGR, uv_frame
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.annotate.markers import ColourModel, MarkerLimits, calibrate, detect_markers

GREEN = ColourModel.from_catalog((90, 255, 120))
LIM4 = MarkerLimits.for_scale(1.0, 4.0)  # the detector searches at the expected marker size
SIZE = (320, 240)


def nearest(found, x, y):
    return min(found, key=lambda m: math.hypot(m.x - x, m.y - y))


def test_subpixel_centroids_under_cast_noise_and_jpeg():
    rng = np.random.default_rng(1)
    errs = []
    for i in range(30):
        pts = [
            (rng.uniform(30, 290), rng.uniform(30, 210), rng.uniform(2.5, 6.0)) for _ in range(3)
        ]
        pts = [
            p
            for j, p in enumerate(pts)
            if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 20 for q in pts[:j])
        ]
        img = uv_frame(SIZE, pts, noise=2.0, quality=90, seed=i)
        found = detect_markers(img, GREEN, MarkerLimits.for_scale(1.0, 4.0))
        assert len(found) == len(pts)
        errs += [
            math.hypot(nearest(found, x, y).x - x, nearest(found, x, y).y - y) for x, y, _ in pts
        ]
    assert np.median(errs) < 0.1
    assert max(errs) < 0.35


@settings(max_examples=40, deadline=None, derandomize=True)
@given(x=st.floats(40, 280), y=st.floats(40, 200), r=st.floats(2.0, 8.0))  # >= 4 px across
def test_centroid_is_subpixel_anywhere(x, y, r):
    img = uv_frame(SIZE, [(x, y, r)], noise=0.0, quality=95)
    found = detect_markers(img, GREEN, MarkerLimits.for_scale(1.0, r))
    assert len(found) == 1
    assert math.hypot(found[0].x - x, found[0].y - y) < 0.25


def test_glare_and_white_highlights_are_never_markers():
    glare = [(100, 100, 25, 0.95), (220, 150, 8, 0.9), (60, 200, 3, 1.0)]  # big, small, saturated
    img = uv_frame(SIZE, [(250, 60, 4)], glare=glare, noise=2.0, seed=3)
    found = detect_markers(img, GREEN, MarkerLimits.for_scale(1.0))
    assert len(found) == 1
    assert math.hypot(found[0].x - 250, found[0].y - 60) < 0.3


def test_marker_under_glare_veil_is_found_unbiased():
    # grey added over the marker does not change its chroma score
    img = uv_frame(SIZE, [(160, 120, 4)], glare=[(165, 118, 30, 0.35)], noise=2.0, seed=4)
    found = detect_markers(img, GREEN, LIM4)
    assert len(found) == 1
    assert math.hypot(found[0].x - 160, found[0].y - 120) < 0.3


@pytest.mark.parametrize("fog", [0.3, 0.6])
def test_violet_fog(fog):
    img = uv_frame(SIZE, [(100, 80, 4), (200, 150, 3)], fog=fog, noise=2.0, seed=5)
    found = detect_markers(img, GREEN, LIM4)
    assert len(found) == 2
    for x, y in [(100, 80), (200, 150)]:
        m = nearest(found, x, y)
        assert math.hypot(m.x - x, m.y - y) < 0.4


def test_motion_blur_keeps_the_centroid():
    img = uv_frame(SIZE, [(150.3, 100.7, 4)], blur=(7.0, 2.0), noise=2.0, seed=6)
    found = detect_markers(img, GREEN, LIM4)
    assert len(found) == 1
    m = found[0]
    assert math.hypot(m.x - 150.3, m.y - 100.7) < 0.3
    assert m.major_px > m.minor_px * 1.3  # smeared along the motion


def test_hidden_ink_gives_no_marker():
    img = uv_frame(SIZE, [], dish=(160, 120, 60), glare=[(150, 110, 20, 0.8)], noise=3.0, seed=7)
    assert detect_markers(img, GREEN, MarkerLimits.for_scale(1.0)) == []


def test_blob_area_limits():
    img = uv_frame(SIZE, [(80, 80, 30), (200, 120, 4), (260, 200, 0.6)], noise=1.0, seed=8)
    lim = MarkerLimits.for_scale(1.0, 4.0)  # expects ~50 px^2 markers
    found = detect_markers(img, GREEN, lim)
    assert [(round(m.x), round(m.y)) for m in found] == [(200, 120)]


def test_confidence_reflects_the_evidence():
    # contrast over local noise (a gain or a veil scales both and changes nothing)
    strong = detect_markers(uv_frame(SIZE, [(100, 100, 4)], noise=1.0, seed=9), GREEN, LIM4)[0]
    faint = detect_markers(
        uv_frame(SIZE, [(100, 100, 4)], fog=0.7, noise=12.0, seed=9), GREEN, LIM4
    )[0]
    assert 0 < faint.confidence < strong.confidence <= 1


def test_index_markers_have_about_twice_the_mass():
    img = uv_frame(SIZE, [(100, 100, 4 * math.sqrt(2)), (200, 100, 4)], noise=2.0, seed=10)
    a, b = sorted(detect_markers(img, GREEN, LIM4), key=lambda m: m.x)
    assert 1.6 < a.mass / b.mass < 2.4


def test_direction_ignores_grey_and_the_cast():
    d = GREEN.direction_bgr()
    assert abs(d.sum()) < 1e-9  # grey scores zero
    cast = np.array(CAST_BGR, float)
    assert d @ cast <= 1e-9  # violet cast scores zero or below


def test_ink_leaning_to_the_cast_is_orthogonalised():
    pink = ColourModel.from_catalog((220, 60, 200))  # a purple-pink ink close to the cast
    d = pink.direction_rgb()
    cast = np.array(pink.cast_rgb) - np.mean(pink.cast_rgb)
    assert abs(d @ cast) < 1e-6
    assert pink.full_score() > 0


def test_grey_ink_is_refused():
    with pytest.raises(ValueError, match="grey"):
        ColourModel.from_catalog((200, 200, 205))


def test_calibration_recovers_the_ink_and_cast():
    true_ink = (60, 255, 175)  # BGR: the catalog says green, the real ink glows yellow-green
    frames = [
        uv_frame(
            SIZE,
            [(60 + 40 * i, 80, 4), (200, 60 + 30 * i, 4)],
            ink_bgr=true_ink,
            noise=2.0,
            seed=20 + i,
        )
        for i in range(5)
    ]
    prior = ColourModel.from_catalog((90, 255, 120))
    cal = calibrate(frames, prior, LIM4)
    assert cal.model.source == "calibrated"
    assert cal.frames == 5
    ink_rgb = np.array(cal.model.ink_rgb)
    want = np.array(true_ink[::-1], float)
    cos = (
        (ink_rgb - ink_rgb.mean())
        @ (want - want.mean())
        / (np.linalg.norm(ink_rgb - ink_rgb.mean()) * np.linalg.norm(want - want.mean()))
    )
    assert cos > 0.97
    cast = np.array(cal.model.cast_rgb)
    assert cast[2] > cast[1]  # violet: blue above green
    found = detect_markers(frames[0], cal.model, LIM4)
    assert len(found) == 2


def test_calibration_without_frames_keeps_the_prior():
    cal = calibrate([], GREEN)
    assert cal.model == GREEN and "no UV frames" in cal.note


@pytest.mark.parametrize("r", [2.2, 3.0, 4.0])
def test_index_marker_weighs_about_twice_a_normal_one(r):
    # keypoints orient the ring by the index marker's mass (twice the area): the surround
    # the blob is measured against must lie outside an index marker, and real markers are
    # up to ~1.3x the expected radius (the limits' mean over the dish's height, blur)
    rn = 1.3 * r
    pts = [(100.0, 120.0, rn), (100.0 + 8 * r, 120.0, rn * math.sqrt(2.0))]
    img = uv_frame(SIZE, pts, noise=2.0, quality=90, seed=5)
    found = detect_markers(img, GREEN, MarkerLimits.for_scale(1.0, r))
    assert len(found) == 2
    normal, index = nearest(found, *pts[0][:2]), nearest(found, *pts[1][:2])
    assert 1.6 <= index.mass / normal.mass <= 2.6


def test_a_moved_or_judged_marker_keeps_every_other_field():
    """Marker.moved / judged (the detector's cheap replace) carry every field they do not
    set, including any field added later."""
    from dataclasses import fields, replace

    from rig.annotate.markers import Marker

    m = Marker(**{f.name: float(i + 1) for i, f in enumerate(fields(Marker))})
    assert m.moved(-1.0, -2.0) == replace(m, x=-1.0, y=-2.0)
    assert m.judged(0.25, 9.5) == replace(m, confidence=0.25, z=9.5)


def test_clipped_marks_the_lacking_channels_at_the_clip_level_alone():
    """markers._clipped: a pixel whose channel the ink lacks is at CLIP_LEVEL or above;
    the ink's own channel clipped (glowing ink) is not."""
    from rig.annotate.markers import CLIP_LEVEL, _clipped

    green = ColourModel.from_catalog((90, 255, 120))  # lacks blue and red (BGR 0 and 2)
    img = np.full((20, 30, 3), 100, np.uint8)
    assert not _clipped(img, green).any()
    img[2, 3, 0] = CLIP_LEVEL
    img[5, 6, 2] = 255
    img[7, 8, 1] = 255  # green: the ink's own
    img[9, 9, 0] = CLIP_LEVEL - 1
    want = np.zeros((20, 30), bool)
    want[2, 3] = want[5, 6] = True
    assert np.array_equal(_clipped(img, green), want)
