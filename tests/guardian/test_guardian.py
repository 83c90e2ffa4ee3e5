"""The guardian process against emulators on loopback: it acts only when its
parent's pipe ends without `disarm`, and each step is confirmed by the device."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from rig.clock import SystemClock
from rig.config import RobotConfig
from rig.guardian import Guardian, GuardSpec, LightsSpec, RobotSpec, log_path_for
from rig.guardian.events import import_guardian_events, read_guardian_log
from rig.guardian.spec import spec_for_rig
from rig.guide.emulator import GrblEmulator
from rig.robots.epuck2 import open_robot
from rig.robots.epuck2.emulator import Epuck2Emulator
from rig.session import SessionReader
from rig.session import channels as ch


def test_spec_round_trips_and_leaves_simulated_devices_out(tmp_path):
    spec = spec_for_rig(
        [RobotSpec("a", "epuck2", "tcp://h:1"), RobotSpec("b", "khepera4", "sim")],
        "sim",
        LightsSpec("usbhub://1-2", 3, 4),
        tmp_path / "s.mcap.guardian.jsonl",
        give_up_s=4.0,
    )
    assert [r.name for r in spec.robots] == ["a"] and spec.guide_url is None
    assert GuardSpec.from_json(spec.to_json()) == spec
    assert log_path_for(tmp_path / "x.mcap").name == "x.mcap.guardian.jsonl"


def test_disarmed_it_exits_without_touching_anything(tmp_path):
    log = tmp_path / "g.jsonl"
    with Epuck2Emulator() as emu:
        url = emu.serve_tcp()
        g = Guardian.start(GuardSpec(robots=(RobotSpec("e", "epuck2", url),), log_path=str(log)))
        g.disarm()
        assert g.proc.returncode == 0
        assert emu.model.set_commands == 0  # it never connected
    assert not log.exists()


def test_released_it_stops_a_moving_robot_and_holds_the_guide(tmp_path):
    session = tmp_path / "s.mcap"
    with Epuck2Emulator() as emu, GrblEmulator(start_z_mm=-50.0) as grbl:
        url = emu.serve_tcp()
        spec = GuardSpec(
            robots=(RobotSpec("e", "epuck2", url),),
            guide_url=grbl.url,
            lights=LightsSpec("fakehub://1-1"),
            log_path=str(log_path_for(session)),
            give_up_s=5.0,
        )
        g = Guardian.start(spec)
        robot = open_robot(RobotConfig("e", "epuck2", url, deadman_s=30), SystemClock())
        robot.set_wheel_speeds(60, -60)
        deadline = time.monotonic() + 5
        while (emu.model.left, emu.model.right) == (0, 0) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert emu.model.left != 0
        robot.link._stopping.set()  # the driver goes quiet, as if its process died
        assert g.release() == 0
        assert (emu.model.left, emu.model.right) == (0, 0)
        assert b"!" in grbl.received
    records = read_guardian_log(session)
    steps = {(r["device"], r["step"]): r["ok"] for r in records}
    assert steps == {
        ("rig", "guard"): True,
        ("robot e", "stop"): True,
        ("guide", "hold"): True,
        ("lights", "off"): True,
    }
    robot_rec = next(r for r in records if r["device"] == "robot e")
    assert robot_rec["after_s"] < 0.5

    # what `rig recover` does with it
    from mcap.writer import Writer

    out = tmp_path / "events.mcap"
    with out.open("wb") as f:
        w = Writer(f)
        w.start(profile="rig")
        assert import_guardian_events(w, session) == 4
        w.finish()
    events = [m.data for m in SessionReader(out).records([ch.EVENT])]
    assert {e["kind"] for e in events} == {"guardian"}
    assert any("robot e stop confirmed" in e["message"] for e in events)


def test_a_device_it_cannot_reach_is_reported_failed_within_give_up(tmp_path):
    log = tmp_path / "g.jsonl"
    spec = GuardSpec(
        robots=(RobotSpec("gone", "epuck2", "tcp://127.0.0.1:9"),),
        log_path=str(log),
        give_up_s=1.0,
    )
    g = Guardian.start(spec)
    t0 = time.monotonic()
    assert g.release() == 1
    assert time.monotonic() - t0 < 4.0
    rec = [json.loads(line) for line in log.read_text().splitlines()][-1]
    assert rec["ok"] is False and "FAILED" in rec["message"] and rec["attempts"] > 1


def test_it_outlives_a_kill_9_of_its_parent_and_ignores_hup_and_int(tmp_path):
    log = tmp_path / "g.jsonl"
    with Epuck2Emulator() as emu:
        url = emu.serve_tcp()
        code = (
            "import sys, time\n"
            "from rig.guardian import Guardian, GuardSpec, RobotSpec\n"
            f"g = Guardian.start(GuardSpec(robots=(RobotSpec('e', 'epuck2', {url!r}),), "
            f"log_path={str(log)!r}))\n"
            "print(g.pid, flush=True)\n"
            "time.sleep(60)\n"
        )
        parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        assert parent.stdout is not None
        pid = int(parent.stdout.readline())
        os.kill(pid, signal.SIGHUP)
        os.kill(pid, signal.SIGINT)
        time.sleep(0.3)
        assert not log.exists()  # neither made it act, nor killed it
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (
            log.exists() and "stop confirmed" in log.read_text()
        ):
            time.sleep(0.02)
        assert "robot e stop confirmed" in log.read_text()


@pytest.mark.sshd
def test_it_stops_a_khepera_over_ssh(tmp_path, sshd):
    url = sshd.url(sshd.python_command("-m", "rig.robots.khepera4.emulator", "--stdio"))
    log = tmp_path / "g.jsonl"
    spec = GuardSpec(robots=(RobotSpec("k", "khepera4", url),), log_path=str(log), give_up_s=20)
    g = Guardian.start(spec)
    assert g.release() == 0
    rec = [json.loads(line) for line in log.read_text().splitlines()][-1]
    assert rec["ok"] is True and "stop confirmed on ssh://" in rec["message"]
