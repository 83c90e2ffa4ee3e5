"""The sweep steers by odometry corrected with the camera: on the simulated rig with
slipping wheels the fused pose follows the truth, raw odometry does not, the robot
stays off the rails, and the session stays deterministic."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import jsonschema
import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.devices import DeviceError
from rig.rig import open_sim_rig
from rig.robots.coverage import reachable
from rig.robots.kinematics import BODY_RADIUS_MM
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from rig.sweep.motion import MotionProgram
from tests.simrig import sim_config, small_config


def _sweep(tmp_path, name, seconds, track=True, dish="soup-bowl", planner="boustrophedon", **sim):
    # the open-loop lanes by default: the rail checks below are about steering one known path
    sections = {"sim": sim, "sweep": {"planner": planner}}
    cfg = load_config(sim_config(tmp_path / name, sections=sections))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / f"{name}.mcap"
    try:
        run_sweep(rig, cfg, d, robot, out, seconds=seconds, sim=True, track=track)
    finally:
        rig.close()
    return out, cfg, robot


def _errors(path):
    """Distance of the odometry and fused poses to the truth at the same rig time."""
    r = SessionReader(path)
    frames = {
        x.data["seq"]: x.data["t"] + (x.data["exposure_s"] + x.data["readout_s"]) / 2
        for x in r.records([ch.FRAME])
    }
    truth = [(frames[x.data["seq"]], *x.data["dish_xy_mm"]) for x in r.records([ch.TRUTH])]
    tt, tx, ty = np.array(truth).T

    def err(topic):
        rows = np.array([(x.data["t"], x.data["x_mm"], x.data["y_mm"]) for x in r.records([topic])])
        if rows.size == 0:
            return np.zeros(0)
        return np.hypot(
            rows[:, 1] - np.interp(rows[:, 0], tt, tx), rows[:, 2] - np.interp(rows[:, 0], tt, ty)
        )

    return err(ch.ROBOT), err(ch.FUSED), tx, ty


def _rail_margin(cfg, robot, tx, ty):
    a = reachable(
        cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
    )
    return float(np.min([tx - a.x0, a.x1 - tx, ty - a.y0, a.y1 - ty]))


def test_strong_slip_fused_pose_follows_truth_and_robot_stays_off_the_rails(tmp_path):
    out, cfg, robot = _sweep(tmp_path, "slip", 20.0, wheel_slip=0.1)
    odo, fused, tx, ty = _errors(out)
    assert odo.max() > 20  # raw odometry drifts
    assert fused.max() < 5.0, fused.max()
    assert _rail_margin(cfg, robot, tx, ty) > 0.0  # never pressed against a rail
    tracks = [x.data for x in SessionReader(out).records([ch.TRACK])]
    assert len(tracks) >= 250 and np.mean([t["used"] for t in tracks]) > 0.95


def test_the_coverage_planner_steers_by_the_fused_pose_and_stays_off_the_rails(tmp_path):
    """The closed loop sends the robot to the arena's edges and corners, turning often:
    with strong slip the fused pose still follows the truth and the body never touches
    a rail (benchmarks/bench_fusion.py runs this for 5 minutes)."""
    out, cfg, robot = _sweep(tmp_path, "cov", 30.0, planner="coverage", wheel_slip=0.1)
    odo, fused, tx, ty = _errors(out)
    assert odo.max() > 20  # raw odometry drifts
    assert fused.max() < 5.0, fused.max()
    assert _rail_margin(cfg, robot, tx, ty) > 0.0
    # steering by odometry alone, the same plan with the same slip touches a rail
    out, cfg, robot = _sweep(tmp_path, "cov-blind", 30.0, False, planner="coverage", wheel_slip=0.1)
    _, _, tx, ty = _errors(out)
    assert _rail_margin(cfg, robot, tx, ty) <= 0.0


def test_without_the_camera_the_same_slip_drives_into_a_rail(tmp_path):
    out, cfg, robot = _sweep(tmp_path, "blind", 20.0, track=False, wheel_slip=0.1)
    odo, fused, tx, ty = _errors(out)
    assert fused.size == 0 and odo.max() > 20
    assert _rail_margin(cfg, robot, tx, ty) <= 0.0


def test_channels_match_their_schemas(tmp_path):
    out, _, _ = _sweep(tmp_path, "schema", 1.0, dish="sauce-dish")
    r = SessionReader(out)
    for topic in (ch.TRACK, ch.FUSED):
        schema = ch.SCHEMAS[topic][1]
        recs = [x.data for x in r.records([topic])]
        assert recs
        for data in recs:
            jsonschema.validate(data, schema)
    tracks = [x.data for x in r.records([ch.TRACK])]
    assert all(t["found"] for t in tracks)


def test_a_robot_left_elsewhere_is_re_anchored_and_counts_coverage_only_where_it_is(
    tmp_path, monkeypatch
):
    """The simulated robot is put 80 mm and 10° away from where the sweep's odometry
    starts (from outside the sweep, as a hand would): the filter re-anchors on the
    camera, `/robot/fused` records that it did (from 0, never decreasing), every frame
    the coverage estimate counts is counted within millimetres of where the dish
    truly was (none at the odometry's wrong place before the first fix), and
    `rig inspect` leaves out the same frames, so it prints the sweep's own figures."""
    cfg = load_config(sim_config(tmp_path / "moved", sections={"sweep": {"planner": "coverage"}}))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    w = rig.sim
    assert w is not None
    w.pose = dataclasses.replace(
        w.pose,
        x_mm=w.pose.x_mm - np.sign(w.pose.x_mm) * 80,  # toward the middle
        heading_rad=w.pose.heading_rad + np.radians(10),
    )
    counted: list[tuple[float, float]] = []
    observe = MotionProgram.observe

    def spy(self, label, pose, z_mm, tilt):
        truth = w.dish_pose()
        counted.append(math.hypot(pose.x_mm - truth.x_mm, pose.y_mm - truth.y_mm))
        return observe(self, label, pose, z_mm, tilt)

    monkeypatch.setattr(MotionProgram, "observe", spy)
    out = tmp_path / "moved.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, seconds=2.0, sim=True)
    finally:
        rig.close()
    fused = [x.data for x in SessionReader(out).records([ch.FUSED])]
    counts = [f["reanchored"] for f in fused]
    assert counts[0] == 0 and counts[-1] >= 1 and counts == sorted(counts)
    # counted where the dish was: the fused pose's error plus a frame's motion
    assert 0 < len(counted) < len(fused) and max(counted) < 10.0, max(counted)
    ri = CliRunner().invoke(main, ["inspect", str(out), "--json"])
    assert ri.exit_code == 0, ri.output
    cov = json.loads(ri.output)["coverage"]
    assert res.figures is not None
    assert cov["dataset_coverage"] == pytest.approx(res.figures.dataset, abs=1e-4)
    assert cov["path_coverage"] == pytest.approx(res.figures.path, abs=1e-4)
    assert cov["pairs_counted"] == res.figures.pairs


def _digest(path) -> str:
    h = hashlib.sha256()
    for rec in SessionReader(path).records():
        h.update(rec.topic.encode())
        h.update(str(rec.log_time_ns).encode())
        h.update(json.dumps(rec.data, sort_keys=True).encode())
    return h.hexdigest()


def test_deterministic_with_slip(tmp_path):
    a, _, _ = _sweep(tmp_path, "a", 1.5, wheel_slip=0.1)
    b, _, _ = _sweep(tmp_path, "b", 1.5, wheel_slip=0.1)
    c, _, _ = _sweep(tmp_path, "c", 1.5, wheel_slip=0.0)
    assert _digest(a) == _digest(b) != _digest(c)


def test_slip_draws_from_its_own_stream(tmp_path):
    """Off, nothing of it exists; on, the world's own random stream draws exactly what
    it drew without it (so sessions without slip are what they were)."""
    cfg0 = load_config(small_config(tmp_path / "w0"))
    cfg1 = load_config(small_config(tmp_path / "w1", wheel_slip=0.1))
    d = cfg0.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg0.robots)
    w0 = open_sim_rig(cfg0, d, robot, use_tilt=True).sim
    w1 = open_sim_rig(cfg1, d, robot, use_tilt=True).sim
    assert w0 is not None and w1 is not None
    assert w0.wheel_slip is None and w1.wheel_slip is not None
    assert w0.dish_yaw_offset == w1.dish_yaw_offset
    assert w0.rng.bit_generator.state == w1.rng.bit_generator.state


class _Link:
    """The simulated robot over a link that fails at rig time `fail_at`; like a real
    robot's, its wheel counters start from zero on every new link."""

    def __init__(self, inner, fail_at=None):
        self.inner = inner
        st = inner.state()
        self.zero = (st.left_mm, st.right_mm)
        self.fail_at = fail_at
        self.name, self.kind, self.axle_mm = inner.name, inner.kind, inner.axle_mm
        self.max_speed_mm_s = inner.max_speed_mm_s

    def _check(self):
        if self.fail_at is not None and self.inner.world.clock.now() >= self.fail_at:
            raise DeviceError("link lost")

    def state(self):
        self._check()
        s = self.inner.state()
        return dataclasses.replace(
            s, left_mm=s.left_mm - self.zero[0], right_mm=s.right_mm - self.zero[1]
        )

    def set_wheel_speeds(self, left, right):
        self._check()
        self.inner.set_wheel_speeds(left, right)

    def stop(self):
        self.inner.stop()  # the robot's dead-man stops it whatever the link does
        self._check()

    def close(self):
        pass


class _Reopen:
    def __init__(self, rig, inner):
        self.rig, self.inner, self.opened = rig, inner, 0

    def open(self, dev):
        self.opened += 1
        return _Link(self.inner)

    def install(self, dev, new):
        self.rig.robot = new


def test_after_a_robot_reconnect_the_fused_pose_stays_on_the_truth(tmp_path, monkeypatch):
    """The robot's link fails mid-sweep and is reopened by the outage machinery; the
    new link counts the wheels from zero, the odometry and the pose filter rebase."""
    import rig.sweep.loop as loop
    from rig.sweep.health import HealthCheck, Limits
    from rig.sweep.outage import OutageControl

    cfg = load_config(small_config(tmp_path / "c", wheel_slip=0.05))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    inner = rig.robot
    rig.robot = _Link(inner, fail_at=6.0)
    reopen = _Reopen(rig, inner)

    def health(cfg, robot, rig, capture, sim):
        ctl = OutageControl(
            rig,
            capture.motion,
            capture.log,
            HealthCheck(Limits.from_config(cfg)),
            reopen,
            10.0,
            1.0,
        )
        capture.admit = ctl.admit
        return ctl, None

    monkeypatch.setattr(loop, "_health", health)
    out = tmp_path / "reconnect.mcap"
    try:
        run_sweep(rig, cfg, d, robot, out, seconds=12.0, sim=True)
    finally:
        rig.close()
    r = SessionReader(out)
    kinds = [x.data["kind"] for x in r.records([ch.EVENT])]
    assert "reconnect" in kinds and "resume" in kinds and reopen.opened == 1
    lefts = np.array([x.data["left_mm"] for x in r.records([ch.ROBOT])])
    assert np.min(np.diff(lefts)) < -100  # the counters did restart from zero
    odo, fused, _, _ = _errors(out)
    assert fused.max() < 5.0, fused.max()
    assert odo.max() < 60.0  # the odometry rebased too (drifting by slip alone)


class _Sink:
    def __init__(self):
        self.messages = []

    def message(self, topic, t, data):
        self.messages.append((topic, data))


def test_the_extent_scale_learns_from_accepted_fixes_only(tmp_path):
    """A tracker box 3 % larger than the model's, both axes' sides trusted: the scale
    moves toward 1.03 on a fix the filter accepts, and not on one it gates out (a box
    80 mm from where the pose is: the tracker on clutter, whose size says nothing)."""
    from rig.robots.kinematics import Pose
    from rig.sweep.tracking import Tracking
    from rig.track.dish import DishFix
    from rig.track.runner import TrackResult

    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    sink = _Sink()
    tr = Tracking(cfg, d, robot, 53.0, True, Pose(0.0, 0.0, 0.0), sink, deterministic=False)
    try:
        cam_h = 560.0

        def result(seq, x_mm, y_mm):
            b = tr.silhouette.box_px(x_mm, y_mm, cam_h, tr.cam, 0.0, 0.0)
            cx, cy, k = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, 1.03
            big = (
                cx - k * (cx - b[0]),
                cy - k * (cy - b[1]),
                cx + k * (b[2] - cx),
                cy + k * (b[3] - cy),
            )
            fix = DishFix(True, (cx, cy), k * (b[2] - b[0]) / 2, big, 1.0, 100)
            return TrackResult(seq, 0.0, fix, cam_h, 0.0, 0.0, 0.0)

        tr._fix(0.0, result(1, 80.0, 0.0))
        assert sink.messages[-1][1]["used"] is False and tr.filter.rejected == 1
        assert sink.messages[-1][1]["sides"] == [True] * 4
        assert tr.extent_scale == 1.0
        tr._fix(0.0, result(2, 0.0, 0.0))
        assert sink.messages[-1][1]["used"] is True
        assert tr.extent_scale == pytest.approx(1.0 + 0.1 * 0.03, abs=1e-4)
    finally:
        tr.close()
