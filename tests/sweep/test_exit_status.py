"""The exit status tells the truth about the safe stop."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

import rig.rig as rigmod
from rig.cli import main
from rig.clock import SimClock
from rig.devices import DeviceError, Light, RobotState
from rig.session import SessionReader
from rig.session import channels as ch
from tests.simrig import small_config


def _sweep(tmp_path, monkeypatch, breaker):
    real = rigmod.open_sim_rig

    def broken(*a, **kw):
        r = real(*a, **kw)
        breaker(r)
        return r

    monkeypatch.setattr(rigmod, "open_sim_rig", broken)
    out = tmp_path / "s.mcap"
    args = ["sweep", "--sim", "--config", str(small_config(tmp_path)), "--dish", "sauce-dish"]
    return CliRunner().invoke(main, [*args, "--frames", "20", "--out", str(out)]), out


def test_a_failed_safe_stop_step_is_printed_and_exits_non_zero(tmp_path, monkeypatch):
    def breaker(r):
        def hold() -> None:
            raise DeviceError("guide sim: no reply to the feed hold")

        r.guide.hold = hold

    res, out = _sweep(tmp_path, monkeypatch, breaker)
    assert res.exit_code == 1, res.output
    assert "safe stop step failed or unconfirmed: guide hold" in res.output
    assert "the rig was stopped" not in res.output
    events = [m.data for m in SessionReader(out).records([ch.EVENT])]
    assert any(e["kind"] == "safe_stop_failed" and "guide hold" in e["message"] for e in events)


def test_an_unconfirmed_robot_stop_counts_as_failed(tmp_path, monkeypatch):
    def breaker(r):
        state = r.robot.state

        def still_moving() -> RobotState:
            s = state()
            return RobotState(s.t, s.left_mm, s.right_mm, 30.0, 30.0)

        r.robot.state = still_moving

    res, _ = _sweep(tmp_path, monkeypatch, breaker)
    assert res.exit_code == 1, res.output
    assert "robot stop" in res.output and "not confirmed" in res.output


def test_every_step_confirmed_exits_zero(tmp_path, monkeypatch):
    res, _ = _sweep(tmp_path, monkeypatch, lambda r: None)
    assert res.exit_code == 0, res.output
    assert "failed" not in res.output


class _Lights:
    def __init__(self) -> None:
        self.light = Light.UV

    def set(self, light: Light) -> object:
        return None  # a hub that ignores the request

    def current(self) -> Light:
        return self.light


def test_lights_that_stay_on_are_reported():
    r = rigmod.Rig.__new__(rigmod.Rig)
    r.lights = _Lights()  # type: ignore[assignment]
    r.clock = SimClock()
    with pytest.raises(DeviceError, match="still uv"):
        r._lights_off()
