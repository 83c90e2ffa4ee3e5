"""The shared driver machinery: dead-man, latest-wins, wrap-free odometry, limits,
failure reporting. A scripted session stands in for the wire protocol."""

from __future__ import annotations

import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.clock import SimClock
from rig.devices import DeviceError, DeviceTimeout, LimitError
from rig.robots.deadman import DeadMan, WrapCounter
from rig.robots.link import LinkedRobot, Reading, RobotLink, WheelUnits, to_native
from rig.transport import TransportError, TransportTimeout


class ScriptedSession:
    url = "mem://scripted"

    def __init__(self) -> None:
        self.commands: list[tuple[int, int]] = []
        self.stops = 0
        self.count = 0
        self.fail_with: BaseException | None = None
        self.closed = False
        self.stop_fails = False
        self.lock = threading.Lock()

    def handshake(self) -> Reading:
        return Reading(0, 0, (1,) * 8, 4.0)

    def exchange(self, left: int, right: int) -> Reading | None:
        with self.lock:
            self.commands.append((left, right))
            if self.fail_with is not None:
                raise self.fail_with
        self.count = (self.count + 5000) % 65536  # wraps int16 every few cycles
        return Reading(self.count - 65536 if self.count > 32767 else self.count, 0)

    def send_stop(self) -> None:
        if self.stop_fails:
            raise TransportError(f"{self.url}: gone")
        self.stops += 1

    def close(self) -> None:
        self.closed = True


def _wait(pred, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.002)


def test_deadman_stops_when_the_caller_goes_quiet_on_a_virtual_clock():
    clock = SimClock()
    s = ScriptedSession()
    link = RobotLink("r", s, clock, deadman_s=0.5, period_s=0.005)
    link.start()
    link.command(300, 300)
    _wait(lambda: s.commands and s.commands[-1] == (300, 300))
    clock.advance_to(0.4)
    time.sleep(0.03)
    assert s.commands[-1] == (300, 300)  # still inside the dead-man time
    link.command(300, 300)  # refreshed at t=0.4
    clock.advance_to(0.8)
    time.sleep(0.03)
    assert s.commands[-1] == (300, 300)
    clock.advance_to(0.95)
    _wait(lambda: s.commands[-1] == (0, 0))
    assert link.stats().deadman_stops == (0.95,)
    assert link.snapshot().sent == (0, 0)
    link.close()
    assert s.stops == 1 and s.closed


def test_latest_command_wins_and_odometry_is_wrap_free():
    s = ScriptedSession()
    link = RobotLink("r", s, SimClock(), period_s=0.002)
    link.start()
    for v in range(1, 50):
        link.command(v, -v)
    _wait(lambda: s.commands[-1] == (49, -49))
    assert len(s.commands) < 49 + 5  # intermediate values may be skipped: latest wins
    _wait(lambda: link.snapshot().left_count > 65536 * 2)  # several wraps, still counting up
    link.close()


def test_transport_loss_fails_the_link_with_name_and_url():
    s = ScriptedSession()
    link = RobotLink("left-robot", s, SimClock(), period_s=0.002)
    link.start()
    s.fail_with = TransportError("mem://scripted: link closed")
    _wait(lambda: link.failed is not None)
    with pytest.raises(DeviceError, match=r"robot 'left-robot' \(mem://scripted\): link lost"):
        link.snapshot()
    with pytest.raises(DeviceError, match="link lost"):
        link.command(1, 1)
    s.stop_fails = True
    with pytest.raises(DeviceError, match="could not confirm the stop on close"):
        link.close()
    assert s.closed


def test_a_silent_device_fails_as_a_timeout_after_the_stall_limit():
    s = ScriptedSession()
    link = RobotLink("r", s, SimClock(), period_s=0.002, stall_timeout_s=0.2)
    link.start()
    s.fail_with = TransportTimeout("mem://scripted: nothing received")
    t0 = time.monotonic()
    _wait(lambda: link.failed is not None)
    assert 0.1 < time.monotonic() - t0 < 1.0  # the stall clock started at the last reading
    with pytest.raises(DeviceTimeout, match=r"no reply for .* s \(limit 0\.2 s\)"):
        link.snapshot()
    link.close()


def test_repeated_garbage_gives_up_clearly():
    from rig.robots.epuck2.codec import ProtocolError

    s = ScriptedSession()
    link = RobotLink("r", s, SimClock(), period_s=0.002, max_protocol_errors=3)
    link.start()
    s.fail_with = ProtocolError("reply out of step")
    _wait(lambda: link.failed is not None)
    with pytest.raises(DeviceError, match="3 bad replies in a row: reply out of step"):
        link.snapshot()
    link.close()


UNITS = WheelUnits(mm_per_count=0.1, mm_s_per_unit=0.5, max_units=1000)


def test_speed_limits_refuse_rather_than_clamp():
    assert to_native(UNITS, "r", 100.0, -500.0) == (200, -1000)
    assert to_native(UNITS, "r", 500.2, 0) == (1000, 0)  # rounding overshoot is clamped
    with pytest.raises(LimitError, match=r"left speed 501.0 mm/s exceeds ±500.0 mm/s"):
        to_native(UNITS, "r", 501.0, 0)
    with pytest.raises(LimitError, match="not a number"):
        to_native(UNITS, "r", 0, float("nan"))


def test_linked_robot_reports_mm_and_refuses_over_limit_without_sending():
    s = ScriptedSession()
    link = RobotLink("r", s, SimClock(), period_s=0.002)
    link.start()
    robot = LinkedRobot("r", link, UNITS, axle_mm=50)
    robot.set_wheel_speeds(100, 50)
    _wait(lambda: robot.state().left_mm_s == 100)
    assert robot.state().right_mm_s == 50 and robot.state().battery_v == 4.0
    assert robot.proximity() == (1,) * 8
    with pytest.raises(LimitError):
        robot.set_wheel_speeds(1000, 0)
    with pytest.raises(LimitError):
        robot.set_native_speeds(1001, 0)
    time.sleep(0.01)
    assert s.commands[-1] == (200, 100)
    robot.stop()
    _wait(lambda: s.commands[-1] == (0, 0))
    robot.close()


def test_deadman_unit():
    d = DeadMan(0.5)
    assert not d.expired(100.0)  # never armed
    d.refresh(1.0)
    assert not d.expired(1.5) and d.expired(1.51)
    d.disarm()
    assert not d.expired(10.0)
    with pytest.raises(ValueError):
        DeadMan(0)


@given(st.lists(st.integers(-30000, 30000), max_size=200), st.integers(-(2**15), 2**15 - 1))
def test_wrap_counter_follows_any_walk_slower_than_half_a_wrap(steps, start):
    c = WrapCounter(16)
    true = start
    c.update(start)
    for d in steps:
        true += d
        c.update((true + 2**15) % 2**16 - 2**15)
    assert c.total == true - start
