"""Frames the camera drops are counted, recorded per frame and reported."""

from __future__ import annotations

import cv2
import numpy as np
from click.testing import CliRunner

from rig.camera import open_camera
from rig.cli import main
from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config


def test_dropped_frames_are_counted_recorded_and_inspected(tmp_path):
    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get("sauce-dish")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=False)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(8):  # white and violet frames, as a replay of an alternating rig
        img = np.full((180, 320, 3), (40, 160, 60) if i % 2 == 0 else (120, 20, 70), np.uint8)
        cv2.imwrite(str(frames / f"{i:03d}.png"), img)
    from dataclasses import replace

    cam_cfg = replace(cfg.camera, url=f"file://{frames}/*.png?pace=1&loop=1&drop=5,17,18")
    sim_camera = rig.camera
    rig.camera = open_camera(cam_cfg, rig.clock)
    out = tmp_path / "d.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=30, sim=True)
    finally:
        rig.camera.close()
        rig.camera = sim_camera
        rig.close()
    assert res.progress.dropped == 3
    meta = [m.data for m in SessionReader(out).records([ch.FRAME])]
    gaps = {m["seq"]: m["dropped_before"] for m in meta if m["dropped_before"]}
    assert gaps == {6: 1, 19: 2}
    r = CliRunner().invoke(main, ["inspect", str(out)])
    assert r.exit_code == 0, r.output
    assert "dropped by the camera (before recorded frames): 3" in r.output
    r = CliRunner().invoke(main, ["annotate", str(out), "--out", str(tmp_path / "ds")])
    # flat colour frames hold no dish: what matters here is that the drops are reported
    assert "dropped by the camera: 3 frames (before seq 6, 19); no pair spans a drop" in r.output


def test_replay_drop_options_are_checked(tmp_path):
    import pytest

    from rig.devices import DeviceError

    cfg = load_config(small_config(tmp_path))
    from dataclasses import replace

    with pytest.raises(DeviceError, match="drop="):
        open_camera(replace(cfg.camera, url=f"file://{tmp_path}/*.png?drop=a"))
