"""The health step and the outage control alone, with hand-made states and devices."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from rig.clock import SimClock
from rig.devices import DeviceError, Frame, GuideState, RobotState, TiltState
from rig.robots.kinematics import Pose
from rig.sweep.health import DeviceHealth, HealthCheck, Limits
from rig.sweep.outage import DeviceOutage, OutageControl
from rig.sweep.steps import Snapshot, take_snapshot


def _frame(seq: int, t: float) -> Frame:
    return Frame(seq, t, 0.005, 0.018, np.zeros((4, 6, 3), np.uint8))


def _snap(t: float, robot_t: float, guide_t: float, tilt_t: float | None = None, **errors: str):
    tilt = None if tilt_t is None else TiltState(tilt_t, 0.0, 0.0, None, None)
    return Snapshot(
        RobotState(robot_t, 0, 0, 0, 0),
        Pose(0, 0, 0),
        GuideState(guide_t, 1.0, "Idle"),
        tilt,
        t=t,
        errors=errors,
    )


LIMITS = Limits(robot_s=0.3, guide_s=0.5, tilt_s=0.5, camera_s=0.1)


@pytest.mark.parametrize(
    "device,limit",
    [("robot", 0.3), ("guide", 0.5), ("tilt", 0.5)],
)
def test_a_state_is_unhealthy_exactly_past_its_own_limit(device, limit):
    """Property: for any age, healthy iff age <= that device's limit, and the others
    stay healthy (locality: one stale device never condemns another)."""
    for age in np.linspace(0.0, 2 * limit, 40):  # never exactly the limit (rounding)
        ages = {"robot": 0.01, "guide": 0.01, "tilt": 0.01, device: float(age)}
        t = 10.0
        snap = _snap(t, t - ages["robot"], t - ages["guide"], t - ages["tilt"])
        v = HealthCheck(LIMITS).judge(_frame(0, t - 0.01), snap)
        assert v.of(device).healthy == (age < limit), age
        others = [d for d in v.devices if d.device != device]
        assert all(d.healthy for d in others)


def test_a_state_that_could_not_be_read_is_unhealthy_at_once():
    snap = _snap(1.0, 1.0, 1.0, robot="link lost")
    v = HealthCheck(LIMITS).judge(_frame(0, 0.99), snap)
    assert [d.device for d in v.unhealthy] == ["robot"]
    assert "link lost" in v.unhealthy[0].describe()
    assert not DeviceHealth("guide", math.inf, 0.5).healthy


def test_the_camera_is_judged_by_frame_age_and_by_the_gap_since_the_last_frame():
    hc = HealthCheck(LIMITS)
    assert hc.judge(_frame(0, 1.0), _snap(1.02, 1.02, 1.02)).healthy
    assert hc.judge(_frame(1, 1.033), _snap(1.05, 1.05, 1.05)).healthy
    stalled = hc.judge(_frame(2, 1.5), _snap(1.51, 1.51, 1.51))  # fresh, but 0.47 s late
    assert [d.device for d in stalled.unhealthy] == ["camera"]
    old = hc.judge(_frame(3, 1.53), _snap(1.8, 1.8, 1.8))  # on time, but 0.27 s old
    assert [d.device for d in old.unhealthy] == ["camera"]


def test_limits_come_from_the_config(tmp_path):
    from rig.config import load_config
    from tests.simrig import sim_config

    cfg = load_config(
        sim_config(tmp_path, sections={"health": {"robot_s": 0.2, "camera_periods": 4}})
    )
    lim = Limits.from_config(cfg)
    assert lim.robot_s == 0.2 and lim.guide_s == 0.5
    assert lim.camera_s == pytest.approx(4 / cfg.camera.fps)


class _Robot:
    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.failed = False
        self.stops = 0

    def state(self) -> RobotState:
        if self.failed:
            raise DeviceError("robot 'r': link lost")
        return RobotState(self.clock.now(), 1.0, 1.0, 0.0, 0.0)

    def stop(self) -> None:
        self.stops += 1
        if self.failed:
            raise DeviceError("robot 'r': link lost")


class _Guide:
    def __init__(self, clock: SimClock) -> None:
        self.clock = clock

    def state(self) -> GuideState:
        return GuideState(self.clock.now(), 0.0, "Idle")


class _Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, str]] = []

    def event(self, kind: str, message: str) -> None:
        self.events.append((kind, message))


class _Motion:
    class follower:
        index = 3
        path = [(0.0, 0.0)] * 10

    class odometry:
        pose = Pose(1.0, 2.0, 0.0)
        rebased = 0

        @classmethod
        def rebase(cls) -> None:
            cls.rebased += 1


class _Reopener:
    def __init__(self, rig: Any, fail_times: int) -> None:
        self.rig = rig
        self.fail_times = fail_times
        self.opened = 0

    def open(self, dev: str) -> Any:
        self.opened += 1
        if self.opened <= self.fail_times:
            raise DeviceError("refused")
        r = _Robot(self.rig.clock)
        return r

    def install(self, dev: str, new: Any) -> None:
        self.rig.robot = new


class _Rig:
    def __init__(self) -> None:
        self.clock = SimClock()
        self.robot: Any = _Robot(self.clock)
        self.guide = _Guide(self.clock)
        self.tilt = None


def _control(rig: _Rig, reopener: Any, reconnect_s: float = 3.0) -> tuple[OutageControl, _Log]:
    log = _Log()
    ctl = OutageControl(
        rig,  # type: ignore[arg-type]
        _Motion(),  # type: ignore[arg-type]
        log,  # type: ignore[arg-type]
        HealthCheck(Limits(camera_s=10.0)),
        reopener,
        reconnect_s=reconnect_s,
        reconnect_after_s=0.5,
    )
    return ctl, log


def _step(rig: _Rig, ctl: OutageControl, last: Snapshot | None, seq: int) -> tuple[bool, Snapshot]:
    import time

    rig.clock.sleep(0.05)
    snap = take_snapshot(rig, _Odo(), last)  # type: ignore[arg-type]
    admitted = ctl.admit(_frame(seq, rig.clock.now()), snap)
    time.sleep(0.002)  # let a reconnect thread run
    return admitted, snap


class _Odo:
    def update(self, left: float, right: float) -> Pose:
        return Pose(0, 0, 0)


def test_a_lost_robot_pauses_reconnects_with_backoff_and_resumes():
    import time

    rig = _Rig()
    reopener = _Reopener(rig, fail_times=2)
    ctl, log = _control(rig, reopener)
    admitted, last = _step(rig, ctl, None, 0)
    assert admitted
    rig.robot.failed = True
    recorded = []
    for seq in range(1, 200):
        ok, last = _step(rig, ctl, last, seq)
        recorded.append(ok)
        if ok and seq > 1:
            break
        time.sleep(0.001)
    kinds = [k for k, _ in log.events]
    assert kinds[0] == "outage" and kinds[-2:] == ["reconnect", "resume"]
    assert reopener.opened == 3  # two refused, the third succeeded
    assert recorded[0] is False  # the frame beside the failed state was not recorded
    assert "waypoint 3 of 10" in log.events[-1][1]


def test_an_outage_longer_than_reconnect_s_ends_the_sweep_naming_the_device():
    rig = _Rig()
    ctl, log = _control(rig, _Reopener(rig, fail_times=10**6), reconnect_s=0.5)
    _, last = _step(rig, ctl, None, 0)
    rig.robot.failed = True
    with pytest.raises(DeviceOutage, match="robot unhealthy"):
        for seq in range(1, 100):
            _, last = _step(rig, ctl, last, seq)
    assert [k for k, _ in log.events] == ["outage"]


def test_a_camera_stuck_in_its_read_pauses_motion_from_the_watchdog():
    import time

    from rig.clock import SystemClock
    from rig.sweep.outage import CameraWatchdog

    rig = _Rig()
    rig.clock = SystemClock()  # type: ignore[assignment]
    rig.robot = _Robot(rig.clock)  # type: ignore[arg-type]
    rig.guide = _Guide(rig.clock)  # type: ignore[arg-type]
    log = _Log()
    ctl = OutageControl(
        rig,  # type: ignore[arg-type]
        _Motion(),  # type: ignore[arg-type]
        log,  # type: ignore[arg-type]
        HealthCheck(Limits(camera_s=0.1)),
        None,
        reconnect_s=5.0,
        reconnect_after_s=0.5,
    )
    t0 = rig.clock.now()
    assert ctl.admit(_frame(0, t0), take_snapshot(rig, _Odo(), None))  # type: ignore[arg-type]
    with CameraWatchdog(ctl).start():
        time.sleep(0.4)  # the loop is stuck in camera.read()
    assert rig.robot.stops == 1
    (kind, message), *_ = log.events
    assert kind == "outage" and message.startswith("camera: no frame for")
    late_s = float(message.split("for ")[1].split()[0])
    assert 0.1 < late_s < 0.3  # noticed within about the limit (it polls 4x per limit)
    # the late frame itself comes 0.4 s after the last: still an outage, not recorded
    now = rig.clock.now()
    assert not ctl.admit(_frame(1, now - 0.01), take_snapshot(rig, _Odo(), None))  # type: ignore[arg-type]
    now = rig.clock.now()
    assert ctl.admit(_frame(2, now - 0.01), take_snapshot(rig, _Odo(), None))  # type: ignore[arg-type]
    assert [k for k, _ in log.events] == ["outage", "resume"]
