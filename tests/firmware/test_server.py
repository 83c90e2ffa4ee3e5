"""The firmware over real loopback TCP, spoken to with raw JSON (no client library),
so the device's own protections are what is tested."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from tiltfw.config import FirmwareConfig
from tiltfw.device import Device
from tiltfw.hardware import FakeOptions, open_fake
from tiltfw.server import Server

from rig.tiltplatform.emulator import TiltEmulator

WATCHDOG_S = 0.3


class Raw:
    """A bare socket speaking JSON lines."""

    def __init__(self, url: str) -> None:
        host, port = url.removeprefix("tcp://").rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=5)
        self.buf = b""
        self.next_id = 1

    def send_line(self, data: bytes) -> None:
        self.sock.sendall(data)

    def recv(self, timeout_s: float = 5.0) -> dict[str, Any]:
        self.sock.settimeout(timeout_s)
        while b"\n" not in self.buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return json.loads(line)

    def call(self, cmd: str, **args: Any) -> dict[str, Any]:
        rid = self.next_id
        self.next_id += 1
        self.send_line(json.dumps({"id": rid, "cmd": cmd, **args}).encode() + b"\n")
        reply = self.recv()
        assert reply["id"] == rid
        return reply

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        reply = self.call(cmd, **args)
        assert reply["ok"], reply
        result: dict[str, Any] = reply["result"]
        return result

    def error(self, cmd: str, **args: Any) -> str:
        reply = self.call(cmd, **args)
        assert not reply["ok"], reply
        code: str = reply["error"]["code"]
        return code

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[TiltEmulator]:
    with TiltEmulator(watchdog_s=WATCHDOG_S, log_path=tmp_path / "fw.log") as emu:
        yield emu


@pytest.fixture
def raw(emulator: TiltEmulator) -> Iterator[Raw]:
    r = Raw(emulator.url)
    yield r
    r.close()


def test_hello_over_tcp(raw: Raw) -> None:
    hello = raw.ok("hello")
    assert hello["firmware"] == "tiltfw" and hello["protocol"] == 1
    assert hello["limits"]["max_tilt_deg"] == 15.0
    assert hello["watchdog_s"] == WATCHDOG_S
    assert hello["servos"] == "fake" and hello["imu"]["part"] == "MPU9250"


def test_limits_are_refused_by_the_device(raw: Raw) -> None:
    assert raw.error("set_tilt", tilt_deg=15.5, direction_deg=0) == "out_of_range"
    assert raw.error("set_tilt", tilt_deg=5, direction_deg=0, heave_mm=50) == "out_of_range"
    assert raw.error("set_tilt", tilt_deg=15, direction_deg=90, heave_mm=-8) == "unreachable"
    assert raw.error("set_tilt", tilt_deg=5, direction_deg=0, rate_dps=-3) == "out_of_range"
    for literal in (b"NaN", b"Infinity", b"-1e999"):
        raw.send_line(b'{"id":9,"cmd":"set_tilt","tilt_deg":' + literal + b',"direction_deg":0}\n')
        assert raw.recv()["error"]["code"] == "not_finite"
    raw.send_line(b'{"id":10,"cmd":"set_tilt","tilt_deg":"5","direction_deg":0}\n')
    assert raw.recv()["error"]["code"] == "bad_request"
    state = raw.ok("get_state")
    assert state["target"]["tilt_deg"] == 0.0 and state["control"] == "none"
    # The slew limit holds whatever rate is asked for.
    assert raw.ok("set_tilt", tilt_deg=15, direction_deg=0, rate_dps=1e6)["rate_dps"] == 60.0
    time.sleep(0.1)
    assert raw.ok("get_state")["commanded"]["tilt_deg"] <= 60.0 * 0.2


def test_long_line_gets_an_error_and_the_connection_stays_sane(raw: Raw) -> None:
    raw.send_line(b'{"id":1,"cmd":"ping","pad":"' + b"x" * 6000 + b'"}\n')
    reply = raw.recv()
    assert reply == {
        "id": None,
        "ok": False,
        "error": {
            "code": "line_too_long",
            "message": "line longer than 4096 bytes; discarded up to the next newline",
        },
    }
    raw.send_line(b"garbage\n")
    assert raw.recv()["error"]["code"] == "bad_json"
    assert raw.ok("ping")["pong"] is True


def test_second_client_is_refused_control_but_may_read(emulator: TiltEmulator, raw: Raw) -> None:
    raw.ok("set_tilt", tilt_deg=4, direction_deg=0)
    other = Raw(emulator.url)
    try:
        reply = other.call("set_tilt", tilt_deg=1, direction_deg=0)
        assert reply["error"]["code"] == "busy"
        assert "another client (127.0.0.1:" in reply["error"]["message"]
        assert "may still use hello, get_state and ping" in reply["error"]["message"]
        state = other.ok("get_state")
        assert state["control"] == "other" and state["target"]["tilt_deg"] == 4.0
        raw.close()  # the controller leaves: the platform levels, control is free
        time.sleep(0.1)
        assert other.ok("get_state")["target"]["tilt_deg"] == 0.0
        other.ok("level")
        assert other.ok("get_state")["control"] == "you"
    finally:
        other.close()


def test_watchdog_levels_after_a_silent_client(emulator: TiltEmulator, raw: Raw) -> None:
    observer = Raw(emulator.url)
    try:
        # the server's last valid message lies between the send and its reply: timed
        # from the send, the trip can only come late, never early (timed from the reply
        # it once measured 0.2992 s against a 0.3 s watchdog)
        last_valid = time.monotonic()
        raw.ok("set_tilt", tilt_deg=10, direction_deg=135, rate_dps=60)
        time.sleep(0.25)  # reaches 10° in 0.17 s; then the controller goes quiet
        assert observer.ok("get_state")["commanded"]["tilt_deg"] == pytest.approx(10.0)
        tripped = None
        while time.monotonic() - last_valid < 2.0:
            state = observer.ok("get_state")
            if state["watchdog"]["state"] == "tripped":
                tripped = time.monotonic() - last_valid
                break
            time.sleep(0.01)
        assert tripped is not None
        assert WATCHDOG_S <= tripped < WATCHDOG_S + 0.25  # one 20 ms tick + polling + load
        time.sleep(10.0 / 30.0 + 0.1)  # ramps down at the default 30°/s
        state = observer.ok("get_state")
        assert state["commanded"]["tilt_deg"] == 0.0
        assert state["pulses_us"] == [1500.0, 1500.0, 1500.0]
    finally:
        observer.close()


def test_a_ninth_client_takes_the_slot_of_the_least_active(emulator: TiltEmulator) -> None:
    clients = [Raw(emulator.url) for _ in range(8)]
    try:
        for c in clients:
            c.ok("ping")
        extra = Raw(emulator.url)
        assert extra.ok("ping")["pong"]
        assert clients[0].recv()["error"]["code"] == "too_many_clients"
        extra.close()
    finally:
        for c in clients:
            c.close()


def test_clone_imu_is_reported_in_hello(tmp_path: Path) -> None:
    with TiltEmulator(extra_args=["--fake-who-am-i", "0x73"]) as emu:
        r = Raw(emu.url)
        hello = r.ok("hello")
        r.close()
    assert hello["imu"] == {"part": "MPU9255", "who_am_i": 0x73}
    assert "clone" in hello["imu_warning"]


def test_sigterm_levels_then_exits_cleanly(tmp_path: Path) -> None:
    log = tmp_path / "fw.log"
    emu = TiltEmulator(log_path=log)
    emu.start()
    r = Raw(emu.url)
    r.ok("set_tilt", tilt_deg=12, direction_deg=10, rate_dps=60)
    time.sleep(0.3)
    t0 = time.monotonic()
    assert emu.stop() == 0
    assert time.monotonic() - t0 < 2.0
    r.close()
    text = log.read_text()
    assert "shutting down: levelling" in text and "stopped, platform level" in text


def test_shutdown_really_levels_the_plant() -> None:
    # In-process, to look at the fake servos after the server loop has ended.
    cfg = FirmwareConfig()
    hw = open_fake(cfg, FakeOptions())
    server = Server(Device(cfg, hw.servos, hw.sensor), "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever)
    thread.start()
    try:
        r = Raw(server.url)
        r.ok("set_tilt", tilt_deg=14, direction_deg=250, rate_dps=60)
        time.sleep(0.4)
        assert hw.plant is not None and hw.plant.pose().tilt_deg == pytest.approx(14.0, abs=0.01)
    finally:
        server.request_stop()
        thread.join(5)
    assert not thread.is_alive()
    assert hw.plant.pulses == pytest.approx((1500.0, 1500.0, 1500.0))
    time.sleep(0.05)
    assert hw.plant.pose().tilt_deg == pytest.approx(0.0, abs=1e-6)
    r.close()


def test_level_calibration_is_saved_and_survives_a_restart(tmp_path: Path) -> None:
    cal = tmp_path / "imu-calibration.json"
    with TiltEmulator(extra_args=["--calibration-file", str(cal)]) as emu:
        r = Raw(emu.url)
        assert r.ok("get_state")["imu"]["calibrated"] is False
        result = r.ok("calibrate_level")
        r.close()
    assert result["saved_to"] == str(cal)
    saved = json.loads(cal.read_text())
    assert saved["accel_offset_g"] == pytest.approx(result["accel_offset_g"], abs=1e-5)
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name] == []  # written atomically
    with TiltEmulator(extra_args=["--calibration-file", str(cal)]) as emu:
        r = Raw(emu.url)
        time.sleep(0.6)  # let the filter settle on the loaded offsets
        state = r.ok("get_state")
        r.close()
    assert state["imu"]["calibrated"] is True
    assert state["measured"]["tilt_deg"] < 0.1


def test_the_emulator_firmware_does_not_outlive_its_launcher(tmp_path: Path) -> None:
    # What the launcher's death looks like from the firmware: its stdin pipe closes.
    emu = TiltEmulator(log_path=tmp_path / "fw.log")
    emu.start()
    proc = emu._proc
    assert proc is not None and proc.stdin is not None
    try:
        proc.stdin.close()
        assert proc.wait(timeout=10) == 0  # a clean exit, not a kill
    finally:
        emu.stop()
    log = (tmp_path / "fw.log").read_text()
    assert "stdin closed" in log and "shutting down: levelling" in log
