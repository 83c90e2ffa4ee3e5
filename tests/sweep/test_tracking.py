"""The sweep steers by odometry corrected with the camera: on the simulated rig with
slipping wheels the fused pose follows the truth, raw odometry does not, the robot
stays off the rails, and the session stays deterministic."""

from __future__ import annotations

import hashlib
import json

import jsonschema
import numpy as np

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.coverage import reachable
from rig.robots.kinematics import BODY_RADIUS_MM
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import sim_config, small_config


def _sweep(tmp_path, name, seconds, track=True, dish="soup-bowl", **sim):
    # the open-loop lanes: the rail checks below are about steering one known path
    sections = {"sim": sim, "sweep": {"planner": "boustrophedon"}}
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
