"""The camera fix (silhouette model) and the pose filter."""

from __future__ import annotations

import math

import numpy as np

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
