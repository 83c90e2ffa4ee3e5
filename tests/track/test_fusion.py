"""The camera fix (silhouette model) and the pose filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.config import load_config
from rig.devices import Light
from rig.rig import open_sim_rig
from rig.robots.kinematics import Pose, integrate
from rig.robots.select import choose_robot, dish_base_z_mm
from rig.track.fusion import PoseFilter
from rig.track.silhouette import Camera, Silhouette
from tests.simrig import small_config


def test_locate_inverts_the_model_and_matches_the_rendered_truth(tmp_path):
    cfg = load_config(small_config(tmp_path, width=640, height=360, seed=3))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    w, cam = rig.sim, rig.camera
    assert w is not None
    i = cam.intrinsics
    c = Camera(i.fx, i.fy, i.cx, i.cy)
    sil = Silhouette(d, dish_base_z_mm(d, robot.kind, w.has_tilt))
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = w.area
        w.pose = Pose(rng.uniform(a.x0, a.x1), rng.uniform(a.y0, a.y1), rng.uniform(0, 6.3))
        w.guide_z = w.guide_target = rng.uniform(0, 300)
        t, p = rng.uniform(0, 15), rng.uniform(0, 6.3)
        w.tilt_vec = w.tilt_target = np.array([t * math.cos(p), -t * math.sin(p)])
        w.set_light(Light.WHITE, w.clock.now() - 0.5)
        f = cam.read()
        truth = cam.truth_message(f.seq)
        box = truth["box_px"]
        centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        x, y = sil.locate(
            centre, truth["camera_height_mm"], c, truth["tilt_deg"], truth["tilt_direction_deg"]
        )
        # the naive fix (image centre scaled at the rim's depth) is off by millimetres
        assert math.dist((x, y), truth["dish_xy_mm"]) < 0.5
    rig.close()


def _drive(filt: PoseFilter, slip: tuple[float, float], steps: int, fixes: bool, rng):
    truth = Pose(0.0, 0.0, 0.0)
    left = right = 0.0
    errs = []
    for k in range(steps):
        t = (k + 1) / 30
        # a wavy path: forward with a slow turn one way then the other
        vl, vr = (60.0, 64.0) if (k // 300) % 2 else (64.0, 60.0)
        dl, dr = vl / 30, vr / 30
        truth = integrate(truth, dl * slip[0], dr * slip[1], 53.0)
        left, right = left + dl, right + dr
        filt.predict(t, left, right)
        if fixes and k % 2 == 0:
            filt.update(t, truth.x_mm + rng.normal(0, 0.5), truth.y_mm + rng.normal(0, 0.5), 0.9)
        errs.append(math.hypot(filt.pose.x_mm - truth.x_mm, filt.pose.y_mm - truth.y_mm))
    return np.array(errs), truth


def test_fixes_hold_the_pose_while_odometry_with_slipping_wheels_drifts():
    rng = np.random.default_rng(1)
    raw, _ = _drive(PoseFilter(Pose(0, 0, 0), 53.0), (0.96, 1.03), 1800, False, rng)
    fused, _ = _drive(PoseFilter(Pose(0, 0, 0), 53.0), (0.96, 1.03), 1800, True, rng)
    assert raw[-1] > 100  # a minute of 3-4 % unequal slip
    assert fused.max() < 2.0


def test_heading_is_learned_from_motion():
    rng = np.random.default_rng(2)
    filt = PoseFilter(Pose(0, 0, math.radians(4)), 53.0)  # placed 4° off
    _, truth = _drive(filt, (1.0, 1.0), 600, True, rng)
    assert abs(filt.pose.heading_rad - truth.heading_rad) < math.radians(1)


def test_a_fix_far_off_is_rejected_and_counted():
    filt = PoseFilter(Pose(0, 0, 0), 53.0)
    filt.predict(0.0, 0.0, 0.0)
    filt.predict(0.1, 5.0, 5.0)
    assert filt.update(0.1, 5.0, 0.2, 1.0)
    before = filt.pose
    assert not filt.update(0.1, 80.0, 40.0, 1.0)
    assert filt.pose == before and filt.estimate().rejected == 1


def test_rebase_keeps_the_pose_when_the_counters_restart_and_lets_fixes_re_anchor():
    filt = PoseFilter(Pose(0, 0, 0), 53.0)
    rng = np.random.default_rng(3)
    _drive(filt, (1.0, 1.0), 300, True, rng)  # settled: a fix 15 mm off would be gated
    before = filt.pose
    filt.rebase()
    filt.predict(11.0, 0.0, 0.0)  # the new link's first reading
    assert filt.pose == before
    filt.predict(11.1, 5.0, 5.0)
    assert math.dist((filt.pose.x_mm, filt.pose.y_mm), (before.x_mm, before.y_mm)) < 6
    # the robot may have coasted while its link was down: a fix 15 mm away is taken
    assert filt.update(11.1, filt.pose.x_mm + 15.0, filt.pose.y_mm, 1.0)


def _path(filt: PoseFilter, truth: Pose, steps: int, rng, outliers=(), t0: float = 0.0):
    """Drive `truth` along a gentle curve, feeding the filter the wheels' travel and a
    fix of the true position every other step (except at `outliers`, where the fix
    is 40 mm off); returns the fix results, the final truth and the errors."""
    left = right = 0.0
    filt.predict(t0, left, right)
    used, errs = [], []
    for k in range(steps):
        t = t0 + (k + 1) / 30
        dl, dr = (64.0 / 30, 60.0 / 30) if (k // 60) % 2 else (60.0 / 30, 64.0 / 30)
        truth = integrate(truth, dl, dr, 53.0)
        left, right = left + dl, right + dr
        filt.predict(t, left, right)
        if k % 2 == 0:
            fx, fy = truth.x_mm + rng.normal(0, 0.5), truth.y_mm + rng.normal(0, 0.5)
            if k in outliers:
                fx, fy = fx + 40.0, fy - 25.0
            used.append(filt.update(t, fx, fy, 0.95))
        errs.append(math.hypot(filt.pose.x_mm - truth.x_mm, filt.pose.y_mm - truth.y_mm))
    return used, truth, np.array(errs)


def _heading_error(filt: PoseFilter, truth: Pose) -> float:
    return abs(math.remainder(filt.pose.heading_rad - truth.heading_rad, 2 * math.pi))


@pytest.mark.parametrize(
    "offset,turn_deg",
    [
        ((60.0, 0.0), 0.0),
        ((-45.0, 70.0), 0.0),
        ((60.0, -40.0), 35.0),
        ((0.0, 0.0), 170.0),
        ((5.0, 0.0), -90.0),
    ],
)
def test_a_robot_not_where_odometry_assumes_is_re_anchored_by_consistent_fixes(offset, turn_deg):
    """Placed elsewhere and turned (a previous sweep left it there): the fixes agree
    with each other, not with the start pose, and the pose moves to them."""
    rng = np.random.default_rng(4)
    truth = Pose(offset[0], offset[1], math.radians(turn_deg))
    filt = PoseFilter(Pose(0, 0, 0), 53.0)
    used, truth, errs = _path(filt, truth, 600, rng)
    assert filt.estimate().reanchored >= 1
    assert sum(used) >= len(used) - 12  # a few at the start, until they agree
    assert errs[-300:].max() < 2.0 and errs[-1] < 1.0
    assert _heading_error(filt, truth) < math.radians(1.5)


def test_an_isolated_wrong_fix_is_still_rejected():
    rng = np.random.default_rng(5)
    filt = PoseFilter(Pose(0, 0, 0), 53.0)
    outliers = {200, 300, 302, 304}  # one alone, then a burst of three that agree
    used, _, errs = _path(filt, Pose(0, 0, 0), 400, rng, outliers)
    for k in outliers:
        assert used[k // 2] is False
    assert filt.estimate().reanchored == 0 and filt.estimate().rejected == len(outliers)
    assert errs.max() < 2.0  # the pose never followed them


def test_clutter_that_stays_put_while_the_robot_drives_is_never_anchored_on():
    """The tracker locked onto something still (a cup on the cloth) for a second and
    a half: its fixes agree with each other but not with any rigid motion of the
    track odometry drove, so they stay rejected."""
    rng = np.random.default_rng(6)
    filt = PoseFilter(Pose(0, 0, 0), 53.0)
    _path(filt, Pose(0, 0, 0), 100, rng)
    before = filt.estimate()
    left = right = 0.0
    filt.rebase()  # (reuse _path's counters from zero: the jump is not motion)
    filt.predict(10.0, left, right)
    filt.P[:2, :2] = np.eye(2) * 0.25  # settled
    for k in range(45):
        left, right = left + 2.0, right + 2.0
        filt.predict(10.0 + (k + 1) / 30, left, right)
        if k % 2 == 0:
            assert not filt.update(10.0 + (k + 1) / 30, 150.0 + rng.normal(0, 0.3), 90.0, 0.95)
    assert filt.estimate().reanchored == 0
    assert filt.estimate().rejected - before.rejected == 23
