"""Device behaviour without sockets: slew, watchdog, control, relax, calibration,
shutdown. A manual clock drives the control ticks and the fake hardware alike."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
from tiltfw.config import FirmwareConfig
from tiltfw.device import DEFERRED, Device
from tiltfw.hardware import FakeOptions, Hardware, open_fake
from tiltfw.protocol import ProtocolError, Request

TICK = 0.02


class Rig:
    def __init__(self, cfg: FirmwareConfig | None = None, who_am_i: int = 0x71) -> None:
        self.t = 1000.0
        self.cfg = cfg or FirmwareConfig()
        self.hw: Hardware = open_fake(
            self.cfg, FakeOptions(who_am_i=who_am_i), now=lambda: self.t, sleep=self.sleep
        )
        self.device = Device(self.cfg, self.hw.servos, self.hw.sensor)
        self.device.start(self.t)
        self.device.connect(1, "a:1")
        self.device.connect(2, "b:2")
        self.replies: list[Any] = []
        self._id = 0

    def sleep(self, s: float) -> None:
        self.t += s

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / TICK)):
            self.t += TICK
            self.replies += self.device.tick(self.t)

    def send(self, conn: int, cmd: str, **args: float) -> Any:
        self._id += 1
        return self.device.handle(
            conn, Request(self._id, cmd, {k: float(v) for k, v in args.items()}), self.t
        )

    def state(self, conn: int = 1) -> dict[str, Any]:
        return self.send(conn, "get_state")

    def refused(self, conn: int, cmd: str, **args: float) -> str:
        with pytest.raises(ProtocolError) as e:
            self.send(conn, cmd, **args)
        return e.value.code


def test_levels_on_start() -> None:
    rig = Rig()
    assert rig.hw.plant is not None
    assert rig.hw.plant.pulses == pytest.approx((1500.0, 1500.0, 1500.0))


def test_slew_rate_is_enforced_and_clamped() -> None:
    rig = Rig()
    r = rig.send(1, "set_tilt", tilt_deg=10, direction_deg=45)
    assert r["rate_dps"] == 30.0 and r["eta_s"] == pytest.approx(1 / 3, abs=1e-3)
    rig.run(0.1)
    assert rig.state()["commanded"]["tilt_deg"] == pytest.approx(3.0, abs=1e-6)
    r = rig.send(1, "set_tilt", tilt_deg=10, direction_deg=225, rate_dps=1000)
    assert r["rate_dps"] == 60.0 and r["rate_clamped"] is True
    rig.run(0.1)  # 3° → 0° → 3° on the other side: straight through level
    s = rig.state()["commanded"]
    assert s["tilt_deg"] == pytest.approx(3.0, abs=1e-6) and s["direction_deg"] == pytest.approx(
        225.0
    )


def test_limits_are_refused_on_the_device() -> None:
    rig = Rig()
    assert rig.refused(1, "set_tilt", tilt_deg=15.01, direction_deg=0) == "out_of_range"
    assert rig.refused(1, "set_tilt", tilt_deg=-16, direction_deg=0) == "out_of_range"
    assert rig.refused(1, "set_tilt", tilt_deg=5, direction_deg=0, heave_mm=11) == "out_of_range"
    assert rig.refused(1, "set_tilt", tilt_deg=5, direction_deg=0, rate_dps=0) == "out_of_range"
    assert rig.refused(1, "set_tilt", tilt_deg=15, direction_deg=90, heave_mm=-8) == "unreachable"
    assert rig.state()["control"] == "none"  # refused commands take no control
    cfg = replace(FirmwareConfig(), limits=replace(FirmwareConfig().limits, max_tilt_deg=8.0))
    assert Rig(cfg).refused(1, "set_tilt", tilt_deg=9, direction_deg=0) == "out_of_range"


def test_watchdog_levels_when_the_controller_goes_quiet() -> None:
    rig = Rig()
    t0 = rig.t
    rig.send(1, "set_tilt", tilt_deg=12, direction_deg=300)
    rig.run(0.98)
    assert rig.device.watchdog.state == "ok"
    rig.run(0.04)  # 1.02 s of silence
    assert rig.device.watchdog.state == "tripped"
    assert rig.device.watchdog.tripped_at == pytest.approx(t0 + 1.02, abs=1e-6)
    s = rig.state(2)
    assert s["control"] == "none" and s["target"]["tilt_deg"] == 0.0
    assert s["watchdog"]["state"] == "tripped" and s["watchdog"]["trips"] == 1
    rig.run(0.5)  # 12° at 30°/s
    assert rig.state(2)["commanded"]["tilt_deg"] == 0.0
    # Control is free again: the other client may take it.
    rig.send(2, "set_tilt", tilt_deg=3, direction_deg=0)
    assert rig.state(2)["control"] == "you"


def test_any_successful_request_feeds_the_watchdog_but_errors_do_not() -> None:
    rig = Rig()
    rig.send(1, "set_tilt", tilt_deg=5, direction_deg=0)
    for _ in range(5):
        rig.run(0.6)
        rig.send(1, "ping")
    assert rig.device.watchdog.state == "ok"
    for _ in range(3):
        rig.run(0.4)
        rig.refused(1, "set_tilt", tilt_deg=99, direction_deg=0)
    assert rig.device.watchdog.state == "tripped"


def test_second_client_may_read_but_not_control() -> None:
    rig = Rig()
    rig.send(1, "set_tilt", tilt_deg=5, direction_deg=0)
    assert rig.refused(2, "set_tilt", tilt_deg=1, direction_deg=0) == "busy"
    assert rig.refused(2, "level") == "busy"
    assert rig.refused(2, "relax") == "busy"
    assert rig.state(2)["control"] == "other"
    assert rig.send(2, "hello")["control"] == "other"
    rig.device.disconnect(1, rig.t)  # controller leaves: level, control free
    assert rig.state(2)["target"]["tilt_deg"] == 0.0
    rig.send(2, "level")
    assert rig.state(2)["control"] == "you"


def test_relax_then_reenergise_at_level() -> None:
    rig = Rig()
    rig.send(1, "set_tilt", tilt_deg=10, direction_deg=0)
    rig.run(0.5)
    rig.send(1, "relax")
    assert rig.hw.plant is not None and rig.hw.plant.pulses is None
    s = rig.state()
    assert s["servos"] == "relaxed" and s["pulses_us"] is None
    rig.send(1, "set_tilt", tilt_deg=6, direction_deg=0)
    rig.run(TICK)
    s = rig.state()
    assert s["servos"] == "on" and s["commanded"]["tilt_deg"] == pytest.approx(0.6)


def test_calibrate_level_replies_when_done_and_blocks_other_control() -> None:
    rig = Rig()
    rig.send(1, "set_tilt", tilt_deg=6, direction_deg=0)
    rig.run(0.3)
    assert rig.send(1, "calibrate_level") is DEFERRED
    assert rig.refused(1, "set_tilt", tilt_deg=1, direction_deg=0) == "calibrating"
    rig.run(2.0)  # levelling 0.2 s + settle 0.4 s + average 0.5 s; no watchdog trip meanwhile
    assert rig.device.watchdog.state == "ok"
    [(conn, rid, result)] = rig.replies
    assert conn == 1 and rid == 2
    # The fake's zero-g offsets (45, −30, 60) mg plus its 0.8° mount tilt towards 30°
    # (−sin0.8°·cos30° = −12 mg in x, −7 mg in y).
    assert result["accel_offset_g"] == pytest.approx([0.033, -0.037, 0.060], abs=0.003)
    assert result["gyro_bias_dps"] == pytest.approx([1.2, -0.8, 0.5], abs=0.05)
    rig.run(0.5)
    assert rig.state()["measured"]["tilt_deg"] == pytest.approx(0.0, abs=0.05)


def test_calibration_needs_an_imu() -> None:
    rig = Rig(who_am_i=0x12)
    assert "0x12" in (rig.hw.sensor.error or "")
    assert rig.refused(1, "calibrate_level") == "no_imu"
    rig.send(1, "set_tilt", tilt_deg=5, direction_deg=0)  # moving still works
    rig.run(0.3)
    s = rig.state()
    assert s["measured"] is None and s["imu"]["ok"] is False
    assert s["commanded"]["tilt_deg"] == pytest.approx(5.0)


def test_shutdown_levels_and_refuses_control() -> None:
    rig = Rig()
    rig.send(1, "set_tilt", tilt_deg=15, direction_deg=100)
    rig.run(0.6)
    rig.device.begin_shutdown(rig.t)
    assert rig.refused(1, "set_tilt", tilt_deg=1, direction_deg=0) == "shutting_down"
    assert not rig.device.shutdown_complete
    rig.run(0.52)  # 15° at the default 30°/s
    assert rig.device.shutdown_complete
    rig.device.close()
    assert rig.hw.plant is not None
    assert rig.hw.plant.pulses == pytest.approx((1500.0, 1500.0, 1500.0))
    assert rig.hw.plant.pose().tilt_deg == pytest.approx(0.0, abs=1e-6)
