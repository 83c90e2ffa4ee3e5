import math

import numpy as np
from ann_synth import nine_layout
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.annotate.keypoints import FLIP_IDX, GRASP_INDEX, assign, order_nine
from rig.annotate.markers import Marker


def markers_for(points, *, drop=(), rim_foreshorten=None, rng=None, shuffle=True):
    """Marker objects for layout points: index markers (kp0, kp4) have 2x the area and
    sqrt(2) the diameter; rim markers on the wall are foreshortened (mass shrinks,
    major axis does not)."""
    rng = rng or np.random.default_rng(0)
    out = []
    for i, (x, y) in enumerate(points):
        if i in drop:
            continue
        size = 2.0 if i in (0, 4) else 1.0
        fs = 1.0
        if i < 4:
            fs = rim_foreshorten[i] if rim_foreshorten is not None else rng.uniform(0.35, 1.0)
        mass = 1000.0 * size * fs * rng.uniform(0.9, 1.1)
        major = 6.0 * math.sqrt(size)
        out.append(Marker(x, y, int(mass / 20), mass, 120.0, major, major * fs, 1.0))
    if shuffle:
        rng.shuffle(out)
    return out


def check(kp, points, drop=()):
    for i, (x, y) in enumerate(points):
        px, py, v = kp.points[i]
        if i in drop:
            assert v == 0 and (px, py) == (0.0, 0.0), i
        else:
            assert v == 2, (i, kp.note)
            assert math.hypot(px - x, py - y) < 1e-6, i


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    yaw=st.floats(0, 360),
    cx=st.floats(150, 500),
    cy=st.floats(100, 300),
    scale=st.floats(0.5, 2.0),
    tilt_amt=st.floats(0, 0.15),  # 1 - cos 32 deg: twice the platform's 15 deg
    tilt_dir=st.floats(0, 360),
    off_x=st.floats(-0.25, 0.25),
    off_y=st.floats(-0.25, 0.25),
    seed=st.integers(0, 1000),
)
def test_nine_ordered_under_any_pose(yaw, cx, cy, scale, tilt_amt, tilt_dir, off_x, off_y, seed):
    rim = 66 * scale
    pts = nine_layout(
        (cx, cy),
        rim,
        25 * scale,
        yaw,
        tilt=(tilt_amt, tilt_dir),
        top_offset=(off_x * rim, off_y * rim),
    )
    kp = order_nine(markers_for(pts, rng=np.random.default_rng(seed)))
    assert kp.oriented
    check(kp, pts)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    yaw=st.floats(0, 360),
    drop=st.sets(st.sampled_from([0, 1, 2, 3, 5, 6, 7]), max_size=3).filter(
        lambda d: len(d & {5, 6, 7}) <= 2
    ),
    seed=st.integers(0, 1000),
)
def test_missing_markers_get_visibility_zero(yaw, drop, seed):
    """Up to three markers hidden, at most two of the pick ring (which faces the camera on
    the flat top and is hidden only with all the ink). With three of the pick ring gone,
    about 0.1% of poses are ambiguous (measured over 20,000); see docs/annotation.md."""
    pts = nine_layout((300, 200), 70, 26, yaw, tilt=(0.15, 30), top_offset=(8, -5))
    kp = order_nine(markers_for(pts, drop=drop, rng=np.random.default_rng(seed)))
    check(kp, pts, drop)


def test_rim_index_hidden_pick_index_orients_both_rings():
    pts = nine_layout((300, 200), 70, 26, 123.0)
    kp = order_nine(markers_for(pts, drop={0}))
    check(kp, pts, {0})


def test_pick_index_hidden_rim_index_by_major_axis():
    pts = nine_layout((300, 200), 70, 26, 200.0)
    kp = order_nine(markers_for(pts, drop={4}, rim_foreshorten=[0.4, 1.0, 0.9, 1.0]))
    check(kp, pts, {4})
    assert "rim index" in kp.note


def test_no_index_seen_means_no_order():
    pts = nine_layout((300, 200), 70, 26, 10.0)
    kp = order_nine(markers_for(pts, drop={0, 4}))
    assert not kp.oriented
    assert kp.points[GRASP_INDEX][2] == 2
    assert all(v == 0 for _, _, v in kp.points[:8])


def test_flip_idx_matches_a_mirrored_image():
    """Mirror the image: the keypoint at index i of the original must be the one the
    ordering calls FLIP_IDX[i] in the mirror (what the YOLO loader assumes)."""
    W = 640
    pts = nine_layout((250, 180), 70, 26, 37.0, tilt=(0.1, 70), top_offset=(6, 3))
    mirrored = [(W - 1 - x, y) for x, y in pts]
    kp_m = order_nine(markers_for(mirrored))
    for i, (x, y) in enumerate(mirrored):
        mx, my, v = kp_m.points[FLIP_IDX[i]]
        assert v == 2 and math.hypot(mx - x, my - y) < 1e-6, i


def test_extra_blob_does_not_steal_a_slot():
    pts = nine_layout((300, 200), 70, 26, 45.0)
    ms = markers_for(pts)
    ms.append(Marker(300 + 200, 200 + 150, 10, 400.0, 80.0, 5.0, 5.0, 0.5))  # far away junk
    kp = order_nine(ms)
    check(kp, pts)
    assert kp.extra_markers == 1


def test_grasp_layout_takes_the_strongest_marker():
    ms = [Marker(10, 10, 5, 100.0, 50, 3, 3, 0.5), Marker(50, 60, 20, 900.0, 120, 6, 6, 1.0)]
    kp = assign(ms, "grasp", 9)
    assert kp.grasp == (50, 60)
    assert len(kp.points) == 9 and all(v == 0 for _, _, v in kp.points[:8])
    assert kp.extra_markers == 1
    assert assign([], "grasp", 1).grasp is None
