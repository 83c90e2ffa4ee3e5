"""The emulators as a user starts them: `python -m ...emulator`, URLs on stdout."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rig.clock import SystemClock
from rig.robots.epuck2.driver import connect_epuck2
from rig.robots.khepera4.driver import connect_khepera4


def _start(*args: str) -> tuple[subprocess.Popen[str], list[str]]:
    proc = subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    return proc, [proc.stdout.readline().strip()]


@pytest.mark.parametrize("flag", ["--pty", "--tcp"])
def test_epuck2_emulator_command_line(flag):
    proc, (url,) = _start("rig.robots.epuck2.emulator", flag)
    try:
        assert url.startswith("serial:///dev/" if flag == "--pty" else "tcp://127.0.0.1:")
        robot = connect_epuck2("e1", url, SystemClock())
        robot.set_native_speeds(100, 100)
        robot.close()
    finally:
        proc.terminate()
        proc.wait(5)


def test_khepera4_emulator_command_line():
    proc, (url,) = _start("rig.robots.khepera4.emulator", "--pty")
    try:
        robot = connect_khepera4("k1", url, SystemClock())
        assert robot.session.version == "E,1"
        robot.close()
    finally:
        proc.terminate()
        proc.wait(5)


def test_robot_modules_import_no_hardware_libraries():
    code = (
        "import sys, rig.robots.epuck2.driver, rig.robots.epuck2.emulator,"
        " rig.robots.khepera4.driver, rig.robots.khepera4.emulator, rig.cli.robot;"
        "print([m for m in ('serial', 'paramiko') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
