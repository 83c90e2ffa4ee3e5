"""The real GRBL driver against the emulated board over a real pty (pyserial)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

from rig.clock import SystemClock
from rig.config import GuideConfig
from rig.devices import DeviceError, DeviceTimeout, LimitError, LinearGuide
from rig.guide import open_guide
from rig.guide.driver import GrblGuide
from rig.guide.emulator import GrblEmulator
from rig.guide.errors import GrblAlarm, GrblError
from rig.transport import TransportError, open_transport

# Quick axis so tests take tenths of seconds: 400 mm/s, 4000 mm/s², fast homing.
FAST = {112: 24000.0, 122: 4000.0, 25: 24000.0, 24: 6000.0}


def connect(emu: GrblEmulator, **kw: object) -> GrblGuide:
    opts: dict[str, object] = {
        "travel_mm": 300.0,
        "speed_mm_s": 400.0,
        "clock": SystemClock(),
        "boot_s": 1.0,
        "reset_wait_s": 0.5,
    }
    opts.update(kw)
    return GrblGuide(open_transport(emu.url, timeout_s=2.0), **opts).connect()  # type: ignore[arg-type]


@pytest.fixture
def emu() -> Iterator[GrblEmulator]:
    e = GrblEmulator(FAST, start_z_mm=-2.0).start()
    yield e
    e.close()


@pytest.fixture
def guide(emu: GrblEmulator) -> Iterator[GrblGuide]:
    g = connect(emu, home_on_connect=True)
    yield g
    g.close()


def test_connect_homes_and_reports_rig_z(emu: GrblEmulator, guide: GrblGuide) -> None:
    assert isinstance(guide, LinearGuide)
    assert guide.version == "1.1h"
    assert guide.settings[132] == 300.0
    s = guide.state()
    # homed to the top, pulled off 1 mm: GRBL MPos -1 = rig z 299 (z = MPos + $132)
    assert s.status == "Idle" and s.z_mm == pytest.approx(299.0)
    assert emu.opens == 1
    assert bytes(emu.received).startswith(b"$$\n")  # nothing before the banner
    assert b"$H\n" in emu.received


def test_unlock_without_homing(emu: GrblEmulator) -> None:
    g = connect(emu)
    try:
        assert b"$X\n" in emu.received and b"$H" not in emu.received
        assert g.state().status == "Idle"
    finally:
        g.close()


def test_line_move_and_wait_idle(emu: GrblEmulator, guide: GrblGuide) -> None:
    guide.line_to(100.0)
    assert b"G90 G21 G53 G1 Z-200.000 F24000.000\n" in emu.received
    guide.wait_idle(10.0)
    assert b"G4 P0.010\n" in emu.received
    s = guide.state()
    assert s.status == "Idle" and s.z_mm == pytest.approx(100.0)
    assert emu.machine.mpos_z == pytest.approx(-200.0)


def test_state_is_a_fresh_timestamped_snapshot(guide: GrblGuide) -> None:
    guide.line_to(250.0, speed_mm_s=100.0)
    time.sleep(0.3)
    s = guide.state()
    assert s.status == "Run" and 250 < s.z_mm < 299
    assert time.monotonic() - s.t < 0.5  # polled at 5 Hz
    guide.wait_idle(10.0)


def test_limits_checked_before_sending(emu: GrblEmulator, guide: GrblGuide) -> None:
    before = bytes(emu.received)
    for z in (-0.001, 300.001, math.nan, math.inf):
        with pytest.raises(LimitError, match=r"outside 0\.\.300"):
            guide.move_to(z)
        with pytest.raises(LimitError):
            guide.line_to(z)
    with pytest.raises(LimitError, match="speed"):
        guide.move_to(10.0, speed_mm_s=0.0)
    time.sleep(0.1)
    assert b"Z" not in bytes(emu.received)[len(before) :]


def test_continuous_move_retargets_latest_wins(emu: GrblEmulator, guide: GrblGuide) -> None:
    guide.move_to(50.0, speed_mm_s=100.0)
    time.sleep(0.5)
    assert guide.state().status == "Jog"
    guide.move_to(250.0)  # reversal: jog cancel, then a new jog
    guide.wait_idle(10.0)
    assert guide.state().z_mm == pytest.approx(250.0)
    assert b"\x85" in emu.received
    assert b"$J=G53 G90 G21 Z-250.000 F6000.000\n" in emu.received
    assert b"$J=G53 G90 G21 Z-50.000 F24000.000\n" in emu.received


def test_continuous_targets_in_one_direction_are_appended_not_cancelled(
    emu: GrblEmulator, guide: GrblGuide
) -> None:
    guide.move_to(250.0, speed_mm_s=150.0)
    start = len(emu.received)
    for z in range(248, 200, -4):  # z(t) fed every 20 ms, like a sweep would
        guide.move_to(float(z), speed_mm_s=150.0)
        time.sleep(0.02)
    guide.wait_idle(10.0)
    sent = bytes(emu.received)[start:]
    assert b"\x85" not in sent  # same direction: blended, no stop-and-go
    assert sent.count(b"$J=") >= 2
    assert guide.state().z_mm == pytest.approx(204.0)


def test_hold_stops_quickly_keeps_position_and_accepts_new_moves(
    emu: GrblEmulator, guide: GrblGuide
) -> None:
    guide.line_to(10.0, speed_mm_s=200.0)
    guide.line_to(200.0)
    time.sleep(0.4)
    guide.hold()
    s = guide.state()
    assert s.status == "Idle"
    assert 10.0 < s.z_mm < 299.0
    assert emu.machine.v == 0.0
    assert emu.machine.state == "Idle"  # Hold:0 + reset: no ALARM:3
    time.sleep(0.3)
    assert guide.state().z_mm == pytest.approx(s.z_mm, abs=0.01)  # queued G1 Z200 dropped
    guide.line_to(150.0)
    guide.wait_idle(10.0)
    assert guide.state().z_mm == pytest.approx(150.0)


def test_feed_hold_and_resume(guide: GrblGuide) -> None:
    guide.line_to(200.0, speed_mm_s=150.0)
    time.sleep(0.2)
    guide.feed_hold()
    time.sleep(0.25)
    assert guide.state().status == "Hold"
    with pytest.raises(DeviceError, match="feed hold"):
        guide.wait_idle(1.0)
    guide.resume()
    guide.wait_idle(10.0)
    assert guide.state().z_mm == pytest.approx(200.0)


def test_grbl_error_carries_meaning(guide: GrblGuide) -> None:
    with pytest.raises(GrblError, match=r"error:20 \(Unsupported or invalid g-code") as e:
        guide.command("G5 Z1")
    assert e.value.code == 20 and "guide serial:///dev/pts/" in str(e.value)
    guide.command("G4 P0")  # the stream is still in step


def test_soft_limit_alarm_raises_with_meaning(emu: GrblEmulator, guide: GrblGuide) -> None:
    # Travel shortened on the board behind the driver's back: only GRBL can catch it.
    guide.command("$132=100")
    with pytest.raises(GrblAlarm, match=r"ALARM:2 \(G-code motion target exceeds machine travel"):
        guide.line_to(150.0)
    with pytest.raises(GrblAlarm, match="reset"):
        guide.move_to(200.0)
    assert guide.state().status == "Alarm"
    guide.reset()
    guide.unlock()
    guide.command("$132=300")
    guide.line_to(250.0)
    guide.wait_idle(10.0)
    assert guide.state().z_mm == pytest.approx(250.0)


def test_hard_limit_alarm_during_wait(emu: GrblEmulator, guide: GrblGuide) -> None:
    guide.line_to(20.0, speed_mm_s=100.0)
    time.sleep(0.3)
    emu.hard_limit()
    with pytest.raises(GrblAlarm, match=r"ALARM:1 \(Hard limit triggered"):
        guide.wait_idle(10.0)


def test_follower_error_surfaces_on_next_call(emu: GrblEmulator, guide: GrblGuide) -> None:
    guide.command("$132=100")  # GRBL now refuses jogs past 100 mm of travel: error:15
    guide.move_to(50.0)
    time.sleep(0.4)
    with pytest.raises(GrblError, match=r"error:15 \(Jog target exceeds machine travel"):
        guide.move_to(60.0)


def test_port_that_never_answers_times_out(emu: GrblEmulator) -> None:
    emu.mute()
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="no GRBL banner") as e:
        connect(emu, boot_s=0.3, reset_wait_s=0.2)
    assert time.monotonic() - t0 < 2.0
    assert emu.url.split("?")[0] in str(e.value)
    assert emu.received.count(b"\x18") == 2  # tried to resync with two soft resets


def test_garbage_before_the_banner_then_resync(emu: GrblEmulator) -> None:
    emu.mute()
    transport = open_transport(emu.url, timeout_s=2.0)
    time.sleep(0.1)
    emu.mute(False)
    emu.inject(b"\xff\x00\x8a\x13garbage\r\n<Idle|MPos:junk\r\n")
    g = GrblGuide(
        transport, travel_mm=300.0, speed_mm_s=400.0, clock=SystemClock(), boot_s=0.3
    ).connect()  # no banner came (muted at boot): the driver soft-resets to resync
    try:
        assert g.garbage_lines >= 2
        assert emu.received.startswith(b"\x18")
        g.line_to(280.0)
        g.wait_idle(10.0)
        assert g.state().z_mm == pytest.approx(280.0, abs=0.01)
    finally:
        g.close()


def test_lost_reply_is_resynchronised_without_reset(emu: GrblEmulator, guide: GrblGuide) -> None:
    emu.mute()
    with pytest.raises(DeviceTimeout, match="no reply to 'G4 P0'"):
        guide.command("G4 P0", timeout_s=0.3)
    emu.mute(False)
    emu.inject(b"ok\r\n")  # the late reply of the timed-out line must not be taken for the next
    guide.line_to(280.0)
    guide.wait_idle(10.0)
    assert guide.state().z_mm == pytest.approx(280.0)
    assert b"$G\n" in emu.received  # the $G probe found the stream's edge again


def test_port_vanishes_mid_move(emu: GrblEmulator, guide: GrblGuide) -> None:
    guide.line_to(10.0, speed_mm_s=100.0)
    time.sleep(0.3)
    emu.vanish()
    t0 = time.monotonic()
    with pytest.raises(TransportError, match="link lost") as e:
        guide.wait_idle(10.0)
    assert time.monotonic() - t0 < 2.0
    assert "guide serial:///dev/pts/" in str(e.value)
    assert guide.state().status == "Disconnected"
    with pytest.raises(TransportError):
        guide.move_to(100.0)
    guide.close()  # must not hang or raise


def test_close_holds_the_guide(emu: GrblEmulator) -> None:
    g = connect(emu, home_on_connect=True)
    g.move_to(20.0, speed_mm_s=100.0)
    time.sleep(0.3)
    g.close()
    time.sleep(0.1)
    z = emu.machine.mpos_z
    assert emu.machine.v == 0.0 and emu.machine.state == "Idle"
    time.sleep(0.2)
    assert emu.machine.mpos_z == z


def test_close_on_a_board_that_stopped_answering_says_the_hold_is_unconfirmed(
    emu: GrblEmulator,
) -> None:
    g = connect(emu, home_on_connect=True)
    g.line_to(150.0, speed_mm_s=10.0)  # 15 s of travel: still moving when close() gives up
    emu.mute()  # a wedged board or USB-serial bridge: the motion goes on, no replies
    with pytest.raises(DeviceError, match=r"could not confirm the hold on close.*still be moving"):
        g.close()
    assert emu.machine.state == "Run"  # it really was still moving
    g.close()  # closed now: a no-op


def test_travel_longer_than_grbl_is_refused(emu: GrblEmulator) -> None:
    with pytest.raises(
        DeviceError, match=r"\$132=300 mm is shorter than the configured travel 400"
    ):
        connect(emu, travel_mm=400.0)


def test_open_guide_with_in_process_emulator() -> None:
    cfg = GuideConfig(url="emulator://", travel_mm=300.0, speed_mm_s=150.0, home_on_connect=False)
    g = open_guide(cfg)
    try:
        g.line_to(295.0)
        g.wait_idle(10.0)
        assert g.state().z_mm == pytest.approx(295.0)
    finally:
        g.close()


def test_open_guide_errors_name_the_url() -> None:
    with pytest.raises(DeviceError, match="sim"):
        open_guide(GuideConfig(url="sim"))
    with pytest.raises(TransportError, match="/dev/nonexistent-guide"):
        open_guide(GuideConfig(url="serial:///dev/nonexistent-guide?baud=115200"))


def test_stop_during_homing_aborts_it() -> None:
    import threading

    with GrblEmulator({**FAST, 25: 600.0}, start_z_mm=-200.0) as e:
        g = connect(e)
        errors: list[BaseException] = []

        def homing() -> None:
            try:
                g.home()
            except BaseException as exc:
                errors.append(exc)

        th = threading.Thread(target=homing)
        th.start()
        time.sleep(0.3)
        assert e.machine.state == "Home"
        g.stop()  # `?` is ignored while homing: the driver falls back to a reset
        th.join(5)
        assert e.machine.state == "Alarm" and e.machine.v == 0.0
        assert errors and "ALARM:6" in str(errors[0])
        g.close()
