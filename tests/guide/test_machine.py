"""The emulated GRBL board, driven directly on a virtual clock (no pty, no sleeps)."""

from __future__ import annotations

import re

import pytest

from rig.guide.machine import BANNER, GrblMachine

FAST = {112: 1380.0, 122: 100.0, 25: 6000.0, 24: 600.0}


class Bench:
    def __init__(self, **kw: object) -> None:
        self.t = 0.0
        self.m = GrblMachine(boot_s=0.0, **kw)  # type: ignore[arg-type]
        self.m.power_up(0.0)
        self.boot = self.m.take_output()

    def send(self, data: bytes) -> bytes:
        self.m.receive(data, self.t)
        return self.m.take_output()

    def run(self, seconds: float, step: float = 0.01) -> bytes:
        out = b""
        end = self.t + seconds
        while self.t < end - 1e-12:
            self.t += step
            self.m.tick(self.t)
            out += self.m.take_output()
        return out

    def status(self) -> tuple[str, float]:
        m = re.match(rb"<([A-Za-z]+(?::\d)?)\|MPos:[-\d.]+,[-\d.]+,([-\d.]+)", self.send(b"?"))
        assert m, "no status report"
        return m.group(1).decode(), float(m.group(2))


def test_power_up_with_homing_is_locked() -> None:
    b = Bench(settings=FAST)
    assert b.boot == BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"
    assert b.send(b"G1 Z-1 F100\n") == b"error:9\r\n"
    assert b.send(b"$J=G91 Z-1 F100\n") == b"error:8\r\n"
    assert b.send(b"$X\n") == b"[MSG:Caution: Unlocked]\r\nok\r\n"
    assert b.status() == ("Idle", 0.0)


def test_no_homing_boots_idle_and_every_line_gets_one_reply() -> None:
    b = Bench(settings={22: 0, 20: 0})
    assert b.boot == BANNER
    # CR and LF each end a line: "\r\n" is two lines, two oks (protocol.c).
    assert b.send(b"\r\n") == b"ok\r\nok\r\n"
    assert b.send(b"G1 Z1\n") == b"error:22\r\n"  # no feed rate yet
    assert b.send(b"G1 Z\n") == b"error:2\r\n"
    assert b.send(b"1\n") == b"error:1\r\n"
    assert b.send(b"G5 Z1\n") == b"error:20\r\n"
    assert b.send(b"G0 G1 Z1\n") == b"error:21\r\n"
    assert b.send(b"G1 Z1 Z2 F1\n") == b"error:25\r\n"
    assert b.send(b"G4\n") == b"error:28\r\n"
    assert b.send(b"$Q\n") == b"error:3\r\n"
    assert b.send(b"G1" + b"0" * 90 + b"\n") == b"error:11\r\n"
    assert b.send(b"g1 z1 f600 (comment) ; rest\n") == b"ok\r\n"


def test_motion_takes_trapezoid_time() -> None:
    b = Bench(settings={22: 0, 20: 0, 112: 1380.0, 122: 100.0})
    assert b.send(b"G90 G21 G53 G1 Z-100 F1380\n") == b"ok\r\n"
    b.run(2.0)
    state, z = b.status()
    assert state == "Run" and -50 < z < -40  # 0.115 s ramp then 23 mm/s
    b.run(2.5)
    state, z = b.status()
    # 100 mm at 23 mm/s with 100 mm/s² ramps: 100/23 + 23/100 = 4.578 s
    assert state == "Run"
    b.run(0.1)
    assert b.status() == ("Idle", -100.0)


def test_g4_ok_waits_for_motion_to_finish() -> None:
    b = Bench(settings={22: 0, 20: 0})
    b.send(b"G1 Z-10 F1380\n")
    assert b.send(b"G4 P0.01\n") == b""
    assert b"ok" not in b.run(0.3)
    assert b.run(0.5).count(b"ok") == 1
    assert b.status() == ("Idle", -10.0)


def test_soft_limit_alarm_is_critical_until_reset() -> None:
    b = Bench(settings=FAST)
    b.send(b"$X\n")
    assert b.send(b"G1 Z5 F100\n") == b"ALARM:2\r\n[MSG:Reset to continue]\r\n"
    assert b.send(b"?") == b""  # ignored in a critical alarm
    assert b.send(b"$X\n") == b""
    assert b.send(b"\x18") == BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"
    assert b.status() == ("Alarm", 0.0)


def test_jog_beyond_travel_is_error_15() -> None:
    b = Bench(settings=FAST)
    b.send(b"$X\n")
    assert b.send(b"$J=G53 G90 Z-301 F100\n") == b"error:15\r\n"
    assert b.send(b"$J=G53 G90 Z-30 X5 M3 F100\n") == b"error:16\r\n"
    assert b.send(b"$J=G53 G90 Z-30\n") == b"error:22\r\n"


def test_jog_cancel_decelerates_to_idle_keeping_position() -> None:
    b = Bench(settings=FAST)
    b.send(b"$X\n")
    assert b.send(b"$J=G53 G90 G21 Z-200 F1380\n") == b"ok\r\n"
    b.run(1.0)
    assert b.status()[0] == "Jog"
    b.send(b"\x85")
    b.run(0.5)
    state, z = b.status()
    assert state == "Idle" and -30 < z < -20
    assert b.send(b"G1 Z-10 F600\n") == b"ok\r\n"  # no lock-out, no alarm


def test_feed_hold_then_reset_keeps_position_without_alarm() -> None:
    b = Bench(settings=FAST)
    b.send(b"$X\n")
    b.send(b"G1 Z-200 F1380\nG1 Z-10\n")
    b.run(1.0)
    b.send(b"!")
    assert b.status()[0] == "Hold:1"
    b.run(0.5)
    state, z = b.status()
    assert state == "Hold:0"
    assert b.send(b"\x18") == BANNER
    assert b.status() == ("Idle", z)


def test_reset_in_motion_raises_alarm_3() -> None:
    b = Bench(settings=FAST)
    b.send(b"$X\n")
    b.send(b"G1 Z-200 F1380\n")
    b.run(0.5)
    assert b.send(b"\x18") == b"ALARM:3\r\n" + BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"


def test_homing_sets_machine_space() -> None:
    b = Bench(settings=FAST, start_z_mm=-120.0)
    assert b.send(b"$H\n") == b""
    assert b.send(b"?") == b""  # no reports while homing (interface.md)
    out = b.run(5.0)
    assert out == b"ok\r\n"
    assert b.status() == ("Idle", -1.0)  # homed to +Z, pulled off $27 = 1 mm


def test_homing_without_switch_fails_with_alarm_9() -> None:
    b = Bench(settings=FAST)
    b.m.switch_broken = True
    b.send(b"$H\n")
    out = b.run(10.0)
    assert out.startswith(b"ALARM:9\r\n" + BANNER)


def test_hard_limit_when_enabled() -> None:
    b = Bench(settings={**FAST, 21: 1, 20: 0}, start_z_mm=-2.0)
    b.send(b"$X\n")
    b.send(b"G1 Z10 F600\n")
    assert b.run(1.0) == b"ALARM:1\r\n[MSG:Reset to continue]\r\n"


def test_settings_print_like_grbl() -> None:
    b = Bench(settings=FAST)
    out = b.send(b"$$\n").decode()
    assert "$0=10\r\n" in out and "$11=0.010\r\n" in out and "$132=300.000\r\n" in out
    assert out.endswith("ok\r\n")
    assert b.send(b"$132=250\n") == b"ok\r\n"
    assert b.m.settings[132] == 250.0


@pytest.mark.parametrize("noise", [b"\xff\xfe\n", b"\x01\x02\x03\n"])
def test_noise_lines_get_an_error_not_a_crash(noise: bytes) -> None:
    b = Bench(settings={22: 0, 20: 0})
    assert b.send(noise) in (b"ok\r\n", b"error:1\r\n")
