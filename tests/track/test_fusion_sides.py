"""The camera fix from the trusted sides of the dish's box (rig.track.sides), and the
filter's gate on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.config import load_config
from rig.robots.kinematics import Pose
from rig.robots.select import choose_robot, dish_base_z_mm
from rig.track.fusion import FilterConfig, PoseFilter
from rig.track.sides import Rails, extent_ratio, locate, trusted_sides
from rig.track.silhouette import Camera, Silhouette
from tests.simrig import small_config

CAM = Camera(160.0, 160.0, 159.5, 89.5)  # 320x180, 90° across
SIZE = (320, 180)
RAILS = Rails(500.0, 320.0, 10.0)


def _silhouette(tmp_path, dish: str) -> Silhouette:
    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    return Silhouette(d, dish_base_z_mm(d, robot.kind, True))


def test_a_side_near_a_rail_or_the_border_is_not_trusted():
    """The rails' images computed here from the arena's numbers (the strip from the
    edge to guard_mm inside it, at the platform, under a pinhole over the origin)."""
    h = 600.0
    right_in, right_out = 159.5 + 160 * 240 / h, 159.5 + 160 * 250 / h
    top_out, top_in = 89.5 - 160 * 160 / h, 89.5 - 160 * 150 / h
    reach = 4.0
    far = (100.0, 70.0, 150.0, 120.0)
    assert trusted_sides([far], RAILS, h, CAM, SIZE, reach) == (True, True, True, True)
    for x1 in (
        right_in - reach + 0.1,
        right_in,
        (right_in + right_out) / 2,
        right_out + reach - 0.1,
    ):
        box = (x1 - 50, 70.0, x1, 120.0)
        assert trusted_sides([box], RAILS, h, CAM, SIZE, reach) == (True, True, False, True)
    for x1 in (right_in - reach - 0.1, right_out + reach + 0.1):
        box = (x1 - 50, 70.0, x1, 120.0)
        assert trusted_sides([box], RAILS, h, CAM, SIZE, reach) == (True, True, True, True)
    box = (100.0, (top_out + top_in) / 2, 150.0, 100.0)
    assert trusted_sides([box], RAILS, h, CAM, SIZE, reach) == (True, False, True, True)
    # either box near: the measured one or the predicted one
    assert trusted_sides([far, box], RAILS, h, CAM, SIZE, reach) == (True, False, True, True)
    # the image border, with no rails at all
    edge = (2.0, 70.0, 60.0, 178.0)
    assert trusted_sides([edge], None, h, CAM, SIZE, reach) == (False, True, True, False)


@pytest.mark.parametrize("dish", ["soup-bowl", "rice-bowl", "dinner-plate"])
def test_an_untrusted_side_cannot_move_the_fix(tmp_path, dish):
    """A box the model predicts at a known position, one side then moved by an error
    injected from outside (what a rail's edge does to the tracker's outline): from
    the three other sides the fix is where the dish is, whatever that side's error,
    while the box centre moves by half of it."""
    sil = _silhouette(tmp_path, dish)
    rng = np.random.default_rng(5)
    for _ in range(20):
        h = rng.uniform(420, 680)
        pos = (rng.uniform(-120, 120), rng.uniform(-60, 60))
        tilt, direction = rng.uniform(0, 15), rng.uniform(0, 360)
        true_box = sil.box_px(*pos, h, CAM, tilt, direction)
        side = int(rng.integers(4))
        err = rng.choice([-1, 1]) * rng.uniform(1.5, 5.0)
        box = list(true_box)
        box[side] += err
        sides = [True] * 4
        sides[side] = False
        centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        start = sil.locate(centre, h, CAM, tilt, direction)
        x, y = locate(sil, tuple(box), tuple(sides), h, CAM, tilt, direction, 1.0, start)
        assert x is not None and y is not None
        assert math.dist((x, y), pos) < 0.05
        mm_per_px = (h - sil.rim_z_mm) / CAM.fx
        assert math.dist(start, pos) > 0.4 * abs(err) * mm_per_px
        # no trusted side on an axis: nothing said about it
        both = list(sides)
        both[(side + 2) % 4] = False
        x2, y2 = locate(sil, tuple(box), tuple(both), h, CAM, tilt, direction, 1.0, start)
        assert (x2 is None) == (side % 2 == 0) and (y2 is None) == (side % 2 == 1)


def test_the_extent_scale_carries_a_size_error_to_the_one_sided_axis(tmp_path):
    """A tracker whose edges sit outside the silhouette (or a dish a little larger
    than the catalog says) shows it on the axis with both sides: its ratio to the
    model corrects the centre taken from one side on the other axis."""
    sil = _silhouette(tmp_path, "soup-bowl")
    h, pos, tilt, direction = 560.0, (60.0, 80.0), 8.0, 30.0
    b = sil.box_px(*pos, h, CAM, tilt, direction)
    k = 1.03  # every extent 3 % larger, about the centre
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    big = (cx - k * (cx - b[0]), cy - k * (cy - b[1]), cx + k * (b[2] - cx), cy + k * (b[3] - cy))
    sides = (True, True, True, False)
    ratio = extent_ratio(sil, big, sides, pos, h, CAM, tilt, direction)
    assert ratio == pytest.approx(k, abs=1e-9)
    x, y = locate(sil, big, sides, h, CAM, tilt, direction, ratio, pos)
    assert x is not None and y is not None and math.dist((x, y), pos) < 0.05
    # without it the one-sided y is off by half the extent error
    _, y1 = locate(sil, big, sides, h, CAM, tilt, direction, 1.0, pos)
    assert y1 is not None and abs(y1 - pos[1]) > 0.5


@pytest.mark.parametrize("gate", [25.0, 9.0])
def test_the_gate_rejects_a_fix_past_its_mahalanobis_distance(gate):
    """A first fix against the start's 10 mm 1σ and its own 1 mm: d² = e² / 101 for an
    error e on one axis, (ex² + ey²) / 101 on both. Just inside the gate it is taken,
    just past it rejected and counted: the gate is the configured one, whatever its
    value, on both axes together (a fix is never of one axis alone)."""
    for k, (ex, ey) in enumerate([(1.0, 0.0), (0.0, 1.0), (0.6, 0.8)]):
        for d2, taken in ((0.97 * gate, True), (1.03 * gate, False)):
            e = math.sqrt(d2 * 101.0)
            filt = PoseFilter(Pose(0.0, 0.0, 0.0), 53.0, FilterConfig(gate=gate))
            filt.predict(0.0, 0.0, 0.0)
            assert filt.update(0.0, e * ex, e * ey, 1.0) is taken, (k, d2)
            after = filt.estimate()
            assert (after.fixes, after.rejected) == ((1, 0) if taken else (0, 1))
            if taken:  # pulled toward the fix by the ratio of the variances, 100 / 101
                assert after.pose.x_mm == pytest.approx(e * ex * 100 / 101)
                assert after.pose.y_mm == pytest.approx(e * ey * 100 / 101)
