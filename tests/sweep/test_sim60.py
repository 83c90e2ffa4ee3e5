"""examples/sim60.toml end to end: in simulation and against the emulators."""

from __future__ import annotations

import re
import shutil

from rig.config import load_config
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_real_rig, open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep, timing_warnings
from tests.simrig import ROOT


def _sim60(tmp_path):
    text = (ROOT / "examples" / "sim60.toml").read_text()
    text = re.sub(r"(?m)^width = \d+", "width = 320", text)
    text = re.sub(r"(?m)^height = \d+", "height = 180", text)
    shutil.copy(ROOT / "examples" / "dishes.toml", tmp_path / "dishes.toml")
    path = tmp_path / "rig60.toml"
    path.write_text(text)
    return load_config(path)


def _labels(out):
    return [m.data["light"] for m in SessionReader(out).records([ch.FRAME])]


def test_sim60_in_simulation(tmp_path):
    cfg = _sim60(tmp_path)
    assert cfg.camera.fps == 60 and timing_warnings(cfg) == []
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / "s.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=240, sim=True)
    finally:
        rig.close()
    truth = [m.data["light"] for m in SessionReader(out).records([ch.TRUTH])]
    labels = _labels(out)
    assert sum(t != "mixed" for t in truth) / len(truth) >= 0.95
    assert sum(a == b for a, b in zip(labels, truth, strict=True)) / len(truth) >= 0.95
    assert res.progress.pairs >= 100


def test_sim60_against_the_emulators(tmp_path):
    cfg = _sim60(tmp_path)
    with EmulatedRig(cfg, tmp_path, replay_frames=60) as em:
        path = tmp_path / "emulated60.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        ecfg = load_config(path)
        d = ecfg.catalog.get("sauce-dish")
        robot = choose_robot(d, ecfg.robots)
        rig = open_real_rig(ecfg, robot, use_tilt=False)
        out = tmp_path / "e.mcap"
        try:
            res = run_sweep(rig, ecfg, d, robot, out, seconds=2.0)
        finally:
            problems = rig.close()
    assert problems == [] and res.stopped_by == "limit"
    labels = _labels(out)
    assert len(labels) >= 60  # a 60 fps camera for 2 s, on a shared machine
    # the emulated LEDs follow the real driver's switching: both lights, few mixed
    assert labels.count("white") >= len(labels) // 4 and labels.count("uv") >= len(labels) // 4
    assert res.progress.pairs >= len(labels) // 5
