"""The e-puck2 driver against its emulator over real transports: a pty opened as
serial:// (the Bluetooth path) and loopback TCP (the Wi-Fi path)."""

from __future__ import annotations

import math
import socket
import time

import pytest

from rig.clock import SystemClock
from rig.config import RobotConfig
from rig.devices import DeviceError, DeviceTimeout, LimitError, MobileRobot
from rig.robots.epuck2 import codec, open_robot
from rig.robots.epuck2.driver import Epuck2, connect_epuck2, epuck2_units
from rig.robots.epuck2.emulator import Epuck2Emulator
from rig.robots.epuck2.sessions import SercomSession, WifiSession
from rig.transport import open_transport

MM_PER_STEP = math.pi * 41.0 / 1000


@pytest.fixture
def emu():
    e = Epuck2Emulator()
    yield e
    e.close()


@pytest.fixture(params=["pty", "tcp"])
def link_url(request, emu):
    return emu.serve_pty() if request.param == "pty" else emu.serve_tcp()


def _wait(pred, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


def test_drives_and_reads_odometry_battery_proximity(emu, link_url):
    clock = SystemClock()
    robot = connect_epuck2("e1", link_url, clock)
    try:
        assert isinstance(robot, MobileRobot) and robot.kind == "epuck2"
        assert robot.max_speed_mm_s == pytest.approx(1000 * MM_PER_STEP)
        robot.set_wheel_speeds(64.4, -32.2)  # 500 and -250 steps/s
        _wait(lambda: (emu.model.left, emu.model.right) == (500, -250))
        t0 = time.monotonic()
        time.sleep(0.3)
        robot.set_wheel_speeds(64.4, -32.2)
        time.sleep(0.05)
        s = robot.state()
        assert abs(s.t - clock.now()) < 0.1
        assert s.left_mm_s == pytest.approx(500 * MM_PER_STEP)
        assert s.right_mm_s == pytest.approx(-250 * MM_PER_STEP)
        travelled = (time.monotonic() - t0) * 500 * MM_PER_STEP
        assert s.left_mm == pytest.approx(travelled, rel=0.25)
        assert s.right_mm == pytest.approx(-travelled / 2, rel=0.25)
        assert s.battery_v == pytest.approx(3400 / 819.2)
        assert robot.proximity() == tuple(emu.model.proximity)
    finally:
        robot.close()
    assert (emu.model.left, emu.model.right) == (0, 0)


def test_step_counter_wrap_becomes_continuous_odometry(emu, link_url):
    emu.model.set_steps(32700, -32700)  # int16 wraps within the first few cycles
    robot = connect_epuck2("e1", link_url, SystemClock())
    try:
        robot.set_native_speeds(1000, -1000)
        time.sleep(0.4)
        robot.set_native_speeds(1000, -1000)
        time.sleep(0.05)
        s = robot.state()
        assert emu.model.steps()[0] > 32768  # the robot's counter did wrap
        assert 0.3 * 1000 * MM_PER_STEP < s.left_mm < 0.7 * 1000 * MM_PER_STEP
        assert s.right_mm == pytest.approx(-s.left_mm, abs=5)
    finally:
        robot.close()


def test_deadman_stops_a_robot_whose_caller_went_quiet(emu, link_url):
    robot = connect_epuck2("e1", link_url, SystemClock(), deadman_s=0.2)
    try:
        t_cmd = time.monotonic()  # before the command, so the bound below is exact
        robot.set_native_speeds(300, 300)
        _wait(lambda: emu.model.left == 300)
        _wait(lambda: emu.model.left == 0, timeout_s=2.0)  # the dead-man's stop arrives
        assert emu.model.speed_log[-1].t - t_cmd >= 0.2  # ...and never before its time
        assert len(robot.link.stats().deadman_stops) == 1
        _wait(lambda: robot.state().left_mm_s == 0)  # the snapshot after the stop's reply
    finally:
        robot.close()


def test_refreshing_keeps_the_deadman_quiet(emu):
    robot = connect_epuck2("e1", emu.serve_pty(), SystemClock(), deadman_s=0.3)
    try:
        for _ in range(8):
            robot.set_native_speeds(200, 200)
            time.sleep(0.05)
        assert emu.model.left == 200 and robot.link.stats().deadman_stops == ()
    finally:
        robot.close()


def test_limits_are_checked_before_sending(emu):
    robot = connect_epuck2("e1", emu.serve_pty(), SystemClock())
    try:
        with pytest.raises(LimitError, match=r"'e1'.*exceeds"):
            robot.set_wheel_speeds(200, 0)
        with pytest.raises(LimitError):
            robot.set_native_speeds(0, -1001)
        time.sleep(0.05)
        assert (emu.model.left, emu.model.right) == (0, 0)
    finally:
        robot.close()


def test_calibrate_bit_is_sent_exactly_once(emu, link_url):
    robot = connect_epuck2("e1", link_url, SystemClock())
    try:
        robot.calibrate_ir()
        _wait(lambda: emu.model.calibrations == 1)
        time.sleep(0.15)  # many more cycles: the bit must not be sent again
        assert emu.model.calibrations == 1
    finally:
        robot.close()


def test_banner_is_drained_before_binary_mode(emu):
    url = emu.serve_pty()
    t = open_transport(url)
    emu.send_banner()  # printed after the port opened, as on a fresh Bluetooth link
    emu.model.set_steps(123, -7)
    robot = Epuck2("e1", SercomSession(t), SystemClock())
    try:
        assert robot.session.version.startswith("Version 2.0")
        assert robot.link.snapshot().left_count == 0  # first reading is the origin
        robot.set_native_speeds(100, 100)
        _wait(lambda: robot.state().left_mm > 0)
    finally:
        robot.close()


def test_a_robot_that_never_answers_times_out_at_open(emu, link_url):
    emu.mute = True
    t = open_transport(link_url) if link_url.startswith("serial") else None
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match=r"robot 'e1' \((serial|tcp)://.*no (answer|reply)"):
        if t is not None:
            Epuck2("e1", SercomSession(t, handshake_timeout_s=0.3), SystemClock())
        else:
            Epuck2(
                "e1", WifiSession(open_transport(link_url), handshake_timeout_s=0.3), SystemClock()
            )
    assert time.monotonic() - t0 < 1.5


def test_device_going_silent_mid_run_fails_clearly(emu):
    url = emu.serve_pty()
    session = SercomSession(open_transport(url), reply_timeout_s=0.05)
    robot = Epuck2("e1", session, SystemClock(), stall_timeout_s=0.3)
    emu.mute = True
    _wait(lambda: robot.link.failed is not None, timeout_s=2)
    with pytest.raises(DeviceTimeout, match=r"robot 'e1' \(serial://.*no reply for"):
        robot.state()
    with pytest.raises(DeviceError, match="could not confirm the stop"):
        robot.close()


def test_garbage_on_the_line_is_survived_and_never_corrupts_odometry(emu):
    robot = connect_epuck2("e1", emu.serve_pty(), SystemClock())
    try:
        robot.set_native_speeds(500, 500)
        for junk in (b"\x02\x00\xff", b"\x10" * 7, bytes(range(40))):
            time.sleep(0.05)
            emu.inject(junk)
        robot.set_native_speeds(500, 500)
        time.sleep(0.2)
        # Compare with the robot's true travel at the moment the snapshot was taken.
        s = robot.state()
        true_mm = emu.model.steps()[0] * MM_PER_STEP
        since = time.monotonic() - s.t
        expected = true_mm - 500 * MM_PER_STEP * since
        assert s.left_mm == pytest.approx(expected, abs=500 * MM_PER_STEP * 0.03)
        assert robot.link.stats().protocol_errors >= 1
        assert robot.link.failed is None
    finally:
        robot.close()


@pytest.mark.parametrize("kind", ["pty", "tcp"])
def test_link_dropped_mid_run_names_robot_and_url(emu, kind):
    url = emu.serve_pty() if kind == "pty" else emu.serve_tcp()
    robot = connect_epuck2("e1", url, SystemClock())
    robot.set_native_speeds(100, 100)
    time.sleep(0.05)
    emu.drop()
    _wait(lambda: robot.link.failed is not None)
    with pytest.raises(DeviceError, match=rf"robot 'e1' \({url}\): link lost"):
        robot.set_native_speeds(0, 0)
    with pytest.raises(DeviceError, match="could not confirm the stop on close"):
        robot.close()


def test_wifi_stall_never_blocks_the_caller_and_the_stop_still_lands(emu):
    robot = connect_epuck2("e1", emu.serve_tcp(), SystemClock(), deadman_s=0.2)
    try:
        robot.set_native_speeds(400, 400)
        _wait(lambda: emu.model.left == 400)
        emu.stall(1.2)
        worst = 0.0
        t_end = time.monotonic() + 0.8
        while time.monotonic() < t_end:  # a 100 Hz capture loop during the stall
            t0 = time.perf_counter()
            robot.state()
            worst = max(worst, time.perf_counter() - t0)
            time.sleep(0.01)
        assert worst < 0.5  # a lock and a copy, never the 1.2 s stall (loose: CI load)
        assert emu.model.left == 400  # stalled: nothing reached the robot yet
        _wait(lambda: emu.model.left == 0, timeout_s=2)  # the dead-man's stop, after the stall
        assert robot.link.failed is None
    finally:
        robot.close()


def _raw_wifi(url: str) -> socket.socket:
    host, port = url.removeprefix("tcp://").split(":")
    return socket.create_connection((host, int(port)), timeout=1)


def test_wifi_emulator_is_silent_until_the_first_valid_packet(emu):
    with _raw_wifi(emu.serve_tcp()) as s:
        s.settimeout(0.15)
        with pytest.raises(TimeoutError):
            s.recv(1)
        s.sendall(b"hello\r\n")  # not a packet: still nothing
        with pytest.raises(TimeoutError):
            s.recv(1)
        s.sendall(codec.encode_wifi_packet(codec.Actuators(), sensors=False))
        assert s.recv(10) == b"\x03"


def test_wifi_emulator_keeps_only_the_newest_of_five_queued(emu):
    with _raw_wifi(emu.serve_tcp()) as s:
        s.sendall(codec.encode_wifi_packet(codec.Actuators(), sensors=False))
        assert s.recv(1) == b"\x03"  # connected and served
        emu.stall(0.2)
        time.sleep(0.05)
        s.sendall(
            b"".join(
                codec.encode_wifi_packet(codec.Actuators(left=v, right=v), sensors=False)
                for v in (10, 20, 30, 40, 50, 60)
            )
        )
        s.settimeout(1)
        assert s.recv(10) == b"\x03"
        s.settimeout(0.15)
        with pytest.raises(TimeoutError):
            s.recv(10)
        assert emu.model.left == 60 and emu.wifi_dropped_packets == 5


def test_open_robot_from_config(emu):
    cfg = RobotConfig(name="dish-bot", kind="epuck2", url=emu.serve_tcp(), deadman_s=0.3)
    robot = open_robot(cfg, SystemClock())
    try:
        assert robot.name == "dish-bot" and robot.link.url == cfg.url
        assert robot.units == epuck2_units()
    finally:
        robot.close()


def test_wifi_url_without_port_uses_1000():
    cfg = RobotConfig(name="e9", kind="epuck2", url="tcp://127.0.0.1")
    with pytest.raises(DeviceError, match=r"robot 'e9'.*127\.0\.0\.1:1000"):
        open_robot(cfg, SystemClock())
