"""`rig robot drive|stop` against emulators: always ends stopped, clear errors."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.robots.epuck2.emulator import Epuck2Emulator
from rig.robots.khepera4.emulator import Kh4Emulator


@pytest.fixture
def epuck():
    e = Epuck2Emulator()
    yield e
    e.close()


def run(*args: str):
    return CliRunner().invoke(main, ["robot", *args], catch_exceptions=False)


def test_drive_in_mm_s_then_stop(epuck):
    url = epuck.serve_tcp()
    r = run(
        "drive",
        "--kind",
        "epuck2",
        "--url",
        url,
        "--left",
        "64.4",
        "--right",
        "-64.4",
        "--seconds",
        "0.4",
    )
    assert r.exit_code == 0, r.output
    assert "done:" in r.output and r.output.strip().endswith("stopped")
    changes = [(c.left, c.right) for c in epuck.model.speed_log]
    assert changes[0] == (500, -500) and changes[-1] == (0, 0)
    assert changes.count((0, 0)) >= 1 and epuck.model.left == 0
    assert len(changes) == 2  # refreshed without the dead-man ever firing in between


def test_drive_raw_units_on_a_khepera_by_config_name(tmp_path: Path):
    emu = Kh4Emulator()
    try:
        url = emu.serve_pty()
        (tmp_path / "dishes.toml").write_text(
            (Path(__file__).parents[3] / "examples" / "dishes.toml").read_text()
        )
        (tmp_path / "rig.toml").write_text(
            f'[rig]\ncatalog = "dishes.toml"\n[robots.khep]\nkind = "khepera4"\nurl = "{url}"\n'
        )
        r = run(
            "drive",
            "khep",
            "--config",
            str(tmp_path / "rig.toml"),
            "--left",
            "300",
            "--right",
            "300",
            "--seconds",
            "0.2",
            "--raw",
        )
        assert r.exit_code == 0, r.output
        modes = [(c.mode, c.left) for c in emu.model.motor_log]
        # connecting stops (D,0,0), then the drive, then the stop and the idle on close
        assert modes == [("speed", 0), ("speed", 300), ("speed", 0), ("idle", 0)]
    finally:
        emu.close()


def test_over_limit_is_refused_and_nothing_moves(epuck):
    r = run(
        "drive", "--kind", "epuck2", "--url", epuck.serve_pty(), "--left", "500", "--right", "0"
    )
    assert r.exit_code == 1 and "exceeds ±128.8 mm/s" in r.output
    assert epuck.model.left == 0


def test_stop_command(epuck):
    url = epuck.serve_pty()
    epuck.model.set_speeds(300, 300)  # left running by someone else
    r = run("stop", "--kind", "epuck2", "--url", url)
    assert r.exit_code == 0 and "stopped" in r.output
    assert epuck.model.left == 0


def test_unreachable_and_silent_robots_exit_nonzero_naming_them(epuck):
    r = run(
        "drive",
        "bot",
        "--kind",
        "epuck2",
        "--url",
        "tcp://127.0.0.1:1",
        "--left",
        "1",
        "--right",
        "1",
    )
    assert r.exit_code == 1
    assert "robot 'bot' (tcp://127.0.0.1:1)" in r.output and "refused" in r.output
    epuck.mute = True
    url = epuck.serve_tcp()
    r = run("stop", "--kind", "epuck2", "--url", url)
    assert r.exit_code == 1 and f"({url})" in r.output and "no reply" in r.output


def test_usage_errors():
    assert run("drive", "--left", "1", "--right", "1").exit_code == 2
    r = run("drive", "--kind", "epuck2", "--url", "sim", "--left", "1", "--right", "1")
    assert r.exit_code == 1 and "url 'sim'" in r.output


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_ctrl_c_kill_or_hangup_stops_the_robot(epuck, sig):
    url = epuck.serve_tcp()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "robot",
            "drive",
            "--kind",
            "epuck2",
            "--url",
            url,
            "--left",
            "50",
            "--right",
            "50",
            "--seconds",
            "30",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 10
        while epuck.model.left == 0:
            assert time.monotonic() < deadline, "never started driving"
            time.sleep(0.01)
        proc.send_signal(sig)  # Ctrl-C, `kill`, or the terminal/SSH session closing
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "interrupted: stopping" in out and out.strip().endswith("stopped")
    assert epuck.model.left == 0 and epuck.model.speed_log[-1].left == 0
