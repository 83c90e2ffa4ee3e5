"""`rig emulate --separate`: each robot and the guide emulator in its own process."""

from __future__ import annotations

import os

from rig.config import load_config
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_real_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config


def test_separate_emulators_serve_a_real_sweep_from_their_own_processes(tmp_path):
    cfg = load_config(small_config(tmp_path))
    with EmulatedRig(cfg, tmp_path, replay_frames=20, separate=True) as em:
        assert set(em.pids) >= {"robots.epuck.url", "robots.khepera.url", "guide.url"}
        assert os.getpid() not in em.pids.values() and len(set(em.pids.values())) == len(em.pids)
        path = tmp_path / "emulated.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        ecfg = load_config(path)
        dish = ecfg.catalog.get("sauce-dish")
        robot = choose_robot(dish, ecfg.robots)
        rig = open_real_rig(ecfg, robot, use_tilt=False)
        try:
            res = run_sweep(rig, ecfg, dish, robot, tmp_path / "s.mcap", seconds=1.0)
        finally:
            assert rig.close() == []
        assert res.stopped_by == "limit"
        states = [m.data for m in SessionReader(tmp_path / "s.mcap").records([ch.ROBOT])]
        assert states[-1]["left_mm"] != states[0]["left_mm"]
        pids = list(em.pids.values())
    for pid in pids:  # gone with the EmulatedRig
        try:
            os.kill(pid, 0)
            alive = os.waitpid(pid, os.WNOHANG) == (0, 0)
        except (ProcessLookupError, ChildProcessError):
            alive = False
        assert not alive
