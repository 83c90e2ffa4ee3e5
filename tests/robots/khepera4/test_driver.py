"""The Khepera IV driver against the kh4server emulator: on a pty (the Bluetooth
path) and as the far side of a real OpenSSH server (the Wi-Fi + SSH path)."""

from __future__ import annotations

import time

import pytest

from rig.clock import SystemClock
from rig.config import RobotConfig
from rig.devices import DeviceError, DeviceTimeout, LimitError, MobileRobot
from rig.robots.khepera4 import codec, open_robot
from rig.robots.khepera4.driver import Khepera4, connect_khepera4
from rig.robots.khepera4.emulator import Kh4Emulator
from rig.robots.khepera4.session import Kh4Session
from rig.transport import open_transport

UNIT = codec.mm_s_per_unit()


@pytest.fixture
def emu():
    e = Kh4Emulator()
    yield e
    e.close()


def _wait(pred, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


def _emulator_command(sshd, *extra: str) -> str:
    return sshd.python_command("-m", "rig.robots.khepera4.emulator", "--stdio", *extra)


def test_drives_over_a_pty_and_stops_then_idles_on_close(emu):
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock())
    assert isinstance(robot, MobileRobot) and robot.kind == "khepera4"
    assert robot.session.version == "E,1"  # the banner before it was skipped
    robot.set_wheel_speeds(100 * UNIT, -50 * UNIT)
    _wait(lambda: (emu.model.left, emu.model.right) == (100, -50))
    time.sleep(0.25)
    robot.set_wheel_speeds(100 * UNIT, -50 * UNIT)
    time.sleep(0.05)
    s = robot.state()
    assert s.left_mm == pytest.approx(0.3 * 100 * UNIT, rel=0.3)
    assert s.right_mm == pytest.approx(-s.left_mm / 2, rel=0.1)
    assert s.left_mm_s == pytest.approx(100 * UNIT) and s.battery_v == pytest.approx(7.65)
    assert robot.proximity()[3] == 900 and len(robot.proximity()) == 12
    robot.close()
    tail = [(c.mode, c.left, c.right) for c in emu.model.motor_log[-2:]]
    assert tail == [("speed", 0, 0), ("idle", 0, 0)]  # D,0,0 then L,0,0
    assert robot.session.released
    assert all(m.flushed == 0 for m in emu.machines)  # never pipelined


def test_connect_resets_the_encoders(emu):
    emu.model.set_motors("speed", 0, 0)
    emu.model._pos = [123456.0, -98765.0]  # a previous program left counts behind
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock())
    try:
        assert emu.model.encoders() == (0, 0)
        assert robot.state().left_mm == 0.0
    finally:
        robot.close()


def test_deadman_stops_with_d00_and_holds(emu):
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock(), deadman_s=0.2)
    try:
        t_cmd = time.monotonic()  # before the command, so the bound below is exact
        robot.set_native_speeds(300, 300)
        _wait(lambda: emu.model.left == 300)
        _wait(lambda: emu.model.left == 0, timeout_s=2)  # the dead-man's stop arrives
        assert emu.model.motor_log[-1].t - t_cmd >= 0.2  # ...and never before its time
        assert emu.model.mode == "speed"  # holding the wheels, not idle
    finally:
        robot.close()


def test_limits(emu):
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock())
    try:
        assert robot.max_speed_mm_s == pytest.approx(1200 * UNIT)
        with pytest.raises(LimitError, match="exceeds"):
            robot.set_wheel_speeds(900, 0)
    finally:
        robot.close()


def test_dollar_error_replies_fail_clearly(emu):
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock())
    emu.model.refuse.add("R")
    _wait(lambda: robot.link.failed is not None)
    with pytest.raises(DeviceError, match=r"robot 'k1' \(serial://.*answered \$ \(error\) to 'R'"):
        robot.state()
    robot.close()  # D,0,0 is still accepted, so the stop is confirmed
    assert emu.model.left == 0


def test_silent_kh4server_times_out_at_open(emu):
    emu.mute = True
    url = emu.serve_pty()
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"robot 'k1' \(serial://.*no answer to 'B'"):
        Khepera4("k1", Kh4Session(open_transport(url), handshake_timeout_s=0.4), SystemClock())
    assert time.monotonic() - t0 < 1.5


def test_noise_on_the_line_is_skipped(emu):
    robot = connect_khepera4("k1", emu.serve_pty(), SystemClock())
    try:
        robot.set_native_speeds(200, 200)
        for junk in (b"\xff\xfe\r\n", b"Init ok...\r\n", b"r,garbage\r\n", b"\x00" * 10):
            emu.inject(junk)
            time.sleep(0.03)
        robot.set_native_speeds(200, 200)
        time.sleep(0.1)
        assert robot.link.failed is None
        # Compare with the robot's true travel at the moment the snapshot was taken.
        s = robot.state()
        true_mm = emu.model.encoders()[0] * codec.mm_per_pulse()
        since = time.monotonic() - s.t
        assert s.left_mm == pytest.approx(true_mm - 200 * UNIT * since, abs=200 * UNIT * 0.03)
    finally:
        robot.close()


def test_pty_dropped_mid_run(emu):
    url = emu.serve_pty()
    robot = connect_khepera4("k1", url, SystemClock())
    robot.set_native_speeds(100, 100)
    time.sleep(0.05)
    emu.drop()
    _wait(lambda: robot.link.failed is not None)
    with pytest.raises(DeviceError, match=rf"robot 'k1' \({url}\): link lost"):
        robot.state()
    with pytest.raises(DeviceError, match="could not confirm the stop"):
        robot.close()


# --- over a real OpenSSH server --------------------------------------------------------------


@pytest.mark.sshd
@pytest.mark.parametrize("pty", ["0", "1"])
def test_drives_over_ssh(sshd, pty):
    url = sshd.url(_emulator_command(sshd), pty=pty)
    robot = connect_khepera4("k-ssh", url, SystemClock(), deadman_s=0.3)
    try:
        assert robot.session.version == "E,1"
        robot.set_native_speeds(500, 500)
        time.sleep(0.2)
        robot.set_native_speeds(500, 500)
        time.sleep(0.05)
        s = robot.state()
        assert s.left_mm == pytest.approx(0.25 * 500 * UNIT, rel=0.35)
        _wait(lambda: robot.state().left_mm_s == 0, timeout_s=1)
        assert len(robot.link.stats().deadman_stops) == 1
    finally:
        robot.close()
    assert robot.session.released


@pytest.mark.sshd
def test_remote_server_dying_mid_run_names_the_exit(sshd):
    command = "timeout 3 " + _emulator_command(sshd)
    robot = connect_khepera4("k-ssh", sshd.url(command), SystemClock())
    robot.set_native_speeds(100, 100)
    _wait(lambda: robot.link.failed is not None, timeout_s=15)
    with pytest.raises(DeviceError, match=r"robot 'k-ssh' \(ssh://.*exit status 124"):
        robot.set_native_speeds(100, 100)
    with pytest.raises(DeviceError, match="could not confirm the stop"):
        robot.close()


@pytest.mark.sshd
def test_missing_server_program_is_reported_at_open(sshd):
    cfg = RobotConfig(name="k9", kind="khepera4", url=sshd.url("kh4server-not-installed"))
    with pytest.raises(DeviceError, match=r"robot 'k9'.*(exit status 127|not found)"):
        open_robot(cfg, SystemClock())


@pytest.mark.sshd
def test_open_robot_from_config_over_ssh(sshd):
    cfg = RobotConfig(name="khep", kind="khepera4", url=sshd.url(_emulator_command(sshd)))
    robot = open_robot(cfg, SystemClock())
    try:
        assert robot.name == "khep" and robot.axle_mm == 105.4
    finally:
        robot.close()


def test_a_password_in_the_url_is_refused_and_never_echoed():
    url = "ssh://root:hunter2@khepera4?command=kh4server"
    cfg = RobotConfig(name="k1", kind="khepera4", url=url)
    with pytest.raises(DeviceError, match=r"'k1' \(ssh://root:\*\*\*@khepera4.*passwords") as e:
        open_robot(cfg, SystemClock())
    assert "hunter2" not in str(e.value)
