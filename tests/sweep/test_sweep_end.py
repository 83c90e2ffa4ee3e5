"""The end of a sweep: the tracker's process is closed beside the safe stop and the
recorder's finish, and a tracker that fails to close still leaves the rig stopped
and the session whole before its error is raised."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rig.config import load_config
from rig.devices import Light
from rig.rig import Rig, open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import SweepFailed, run_sweep
from rig.sweep.tracking import Tracking
from tests.simrig import small_config


def _soup_sweep(tmp_path: Path) -> tuple[Rig, Callable[[], object], Path]:
    """A simulated soup-bowl rig, and a 12-frame sweep of it recorded to the path given."""
    cfg = load_config(small_config(tmp_path))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / "s.mcap"
    return rig, lambda: run_sweep(rig, cfg, d, robot, out, frames=12, sim=True), out


def test_a_tracker_failing_to_close_leaves_the_rig_stopped_and_the_session_whole(
    tmp_path, monkeypatch
):
    real_close = Tracking.close

    def broken_close(self: Tracking) -> None:
        real_close(self)  # the process ends, then the error
        raise RuntimeError("tracker close failed")

    monkeypatch.setattr(Tracking, "close", broken_close)
    rig, sweep, out = _soup_sweep(tmp_path)
    try:
        with pytest.raises(SweepFailed, match="tracker close failed") as failed:
            sweep()
        assert failed.value.result.progress.frames == 12  # what was recorded is said
    finally:
        rig.close()
    w = rig.sim
    assert w.wheel_cmd == (0.0, 0.0)
    assert w.requested_light == Light.OFF
    with out.open("rb") as f:
        assert make_reader(f).get_summary() is not None  # finished, summary and all
    events = [e.data for e in SessionReader(out).records([ch.EVENT])]
    assert events[-1]["kind"] == "stop"
    assert SessionReader(out).topics_present()[ch.IMAGE] == 12


def test_a_failed_set_up_whose_tracker_close_fails_still_closes_the_recorder(tmp_path, monkeypatch):
    from rig.session import process
    from rig.sweep import loop

    closed: list[str] = []
    real_close = process.RecorderProcess.close

    def counted_close(self: process.RecorderProcess) -> None:
        closed.append("recorder")
        real_close(self)

    def broken_close(self: Tracking) -> None:
        raise RuntimeError("tracker close failed")

    def broken_health(*a: object) -> None:
        raise OSError("the set-up failed")

    monkeypatch.setattr(process.RecorderProcess, "close", counted_close)
    monkeypatch.setattr(Tracking, "close", broken_close)
    monkeypatch.setattr(loop, "_health", broken_health)
    rig, sweep, out = _soup_sweep(tmp_path)
    try:
        with pytest.raises(OSError, match="the set-up failed") as failed:
            sweep()
    finally:
        rig.close()
    assert closed == ["recorder"]
    assert any("tracker close failed" in n for n in failed.value.__notes__)
    with out.open("rb") as f:
        assert make_reader(f).get_summary() is not None
