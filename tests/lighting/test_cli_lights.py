"""`rig lights` on the fake backend."""

from __future__ import annotations

from click.testing import CliRunner

from rig.cli import main


def run(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, ["lights", *args])
    return r.exit_code, r.output


def test_white_prints_the_exact_transfers() -> None:
    code, out = run("white", "--fake")
    assert code == 0, out
    assert "lights fakehub://1-1: white" in out
    assert "bmRequestType=0x23 bRequest=0x01 wValue=0x0008 wIndex=2" in out  # UV off
    assert "bmRequestType=0x23 bRequest=0x03 wValue=0x0008 wIndex=1" in out  # white on


def test_uv_for_a_while_then_off() -> None:
    code, out = run("uv", "--fake", "--seconds", "0", "--uv-port", "3")
    assert code == 0, out
    assert "wIndex=3" in out and "off after 0 s" in out


def test_status_reads_back_both_halves_of_a_usb3_hub() -> None:
    code, out = run("status", "--fake", "--url", "usbhub://1-3")
    assert code == 0, out
    assert "hub 1-3 + 2-3" in out
    assert "white port 1: on (wPortStatus=0x0100, wPortStatus=0x02A0)" in out
    assert "a fake hub is created afresh by every command" in out


def test_ganged_hub_refused_non_zero() -> None:
    code, out = run("white", "--fake", "--url", "usbhub://1-2")
    assert code == 1 and "ganged power switching" in out and "fakehub://1-2" in out


def test_usage_errors() -> None:
    assert run("white")[0] == 2
    code, out = run("white", "--fake", "--white-port", "2")
    assert code == 2 and "both on port 2" in out
