"""`rig tilt ...` through click, against the emulated firmware."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.clock import SystemClock
from rig.tiltplatform import TiltClient, TiltEmulator


@pytest.fixture(scope="module")
def url() -> Iterator[str]:
    with TiltEmulator(watchdog_s=0.5) as emu:
        yield emu.url


def run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output


def test_status_reads_without_taking_control(url: str) -> None:
    owner = TiltClient(url, SystemClock()).connect()
    try:
        owner.set_tilt(3.0, 90.0)
        owner.wait_until_settled(5.0, min_age_s=0.05)
        code, out = run("tilt", "status", "--url", url)
        assert code == 0, out
        assert "firmware:  tiltfw 0.1.0 (build source, protocol 1), servos fake" in out
        assert "commanded:   3.00° towards   90.0°" in out
        assert "control: other" in out
        # ...and leaving did not level the owner's tilt.
        assert owner.request("get_state")["target"]["tilt_deg"] == 3.0
    finally:
        owner.close()


def test_status_json(url: str) -> None:
    code, out = run("tilt", "status", "--url", url, "--json")
    assert code == 0, out
    doc = json.loads(out)
    assert doc["hello"]["firmware"] == "tiltfw" and "watchdog" in doc["state"]


def test_set_holds_then_levels(url: str) -> None:
    code, out = run("tilt", "set", "6", "-45", "--url", url, "--hold", "0.7", "--rate", "60")
    assert code == 0, out
    assert "commanded:   6.00° towards  315.0°" in out  # held past the 0.5 s watchdog
    observer = TiltClient(url, SystemClock()).connect()
    try:
        raw = observer.request("get_state")
        assert raw["target"]["tilt_deg"] == 0.0 and raw["watchdog"]["trips"] == 0
    finally:
        observer.close(level=False)


def test_set_refuses_out_of_range(url: str) -> None:
    code, out = run("tilt", "set", "16", "0", "--url", url)
    assert code == 2 and "tilt 16° is outside ±15°" in out


def test_level_and_calibrate(url: str) -> None:
    code, out = run("tilt", "calibrate", "--url", url)
    assert code == 0, out
    assert "accelerometer offset" in out and "gyro bias" in out
    code, out = run("tilt", "level", "--url", url)
    assert code == 0, out
    assert "commanded:   0.00°" in out


def test_unreachable_firmware_is_a_clear_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, out = run("tilt", "status", "--url", f"tcp://127.0.0.1:{port}", "--timeout", "0.5")
    assert code == 1 and "cannot reach the tilt platform" in out
    assert "refused" in out
