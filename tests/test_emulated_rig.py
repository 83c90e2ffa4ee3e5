"""One short real-time sweep with the real drivers against the emulators on loopback."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_real_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("emu")
    cfg = load_config(small_config(tmp))
    with EmulatedRig(cfg, tmp, replay_frames=40) as em:
        path = tmp / "emulated.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        yield path, em


def test_rewrite_urls_keeps_comments_and_replaces_each_device():
    text = (
        '[rig]\ncatalog = "d.toml"  # cat\n[camera]\nurl = "sim"   # the camera\n'
        '[robots.a]\nurl = "sim"\n'
    )
    out = rewrite_urls(
        text, {"camera.url": "opencv://0", "robots.a.url": "tcp://h:1"}, catalog="/c.toml"
    )
    assert out == (
        '[rig]\ncatalog = "/c.toml"  # cat\n[camera]\nurl = "opencv://0"   # the camera\n'
        '[robots.a]\nurl = "tcp://h:1"\n'
    )


def test_real_time_sweep_with_real_drivers(emulated, tmp_path):
    path, _ = emulated
    cfg = load_config(path)
    dish = cfg.catalog.get("soup-bowl")  # khepera4 over a pty, with the tilt firmware
    robot = choose_robot(dish, cfg.robots)
    assert robot.kind == "khepera4" and robot.has_tilt
    rig = open_real_rig(cfg, robot, use_tilt=True)
    out = tmp_path / "real.mcap"
    try:
        res = run_sweep(rig, cfg, dish, robot, out, seconds=2.0)
    finally:
        problems = rig.close()
    assert problems == []
    assert res.stopped_by == "limit"
    r = SessionReader(out)
    counts = r.topics_present()
    assert 40 <= counts[ch.IMAGE] <= 70  # a 30 fps camera for 2 s
    robot_states = [m.data for m in r.records([ch.ROBOT])]
    assert robot_states[-1]["left_mm"] != robot_states[0]["left_mm"]  # the emulated wheels turned
    tilt = [m.data for m in r.records([ch.TILT])]
    assert any(t["measured_tilt_deg"] is not None for t in tilt)  # the firmware's fake IMU answered
    assert counts[ch.LIGHTS] >= 40
    labels = [m.data["light"] for m in r.records([ch.FRAME])]
    assert labels.count("white") >= 15 and labels.count("uv") >= 15


def test_epuck_sweep_over_tcp(emulated, tmp_path):
    path, _ = emulated
    out = tmp_path / "epuck.mcap"
    result = CliRunner().invoke(
        main,
        [
            "sweep",
            "--config",
            str(path),
            "--dish",
            "sauce-dish",
            "--seconds",
            "1",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "epuck (epuck2)" in result.output
    assert SessionReader(out).topics_present()[ch.IMAGE] >= 20


def test_doctor_reports_every_device_with_latency(emulated):
    path, _ = emulated
    r = CliRunner().invoke(main, ["doctor", "--config", str(path)])
    assert r.exit_code == 0, r.output
    for name in (
        "robot epuck (epuck2)",
        "robot khepera (khepera4)",
        "guide",
        "lights",
        "camera",
        "tilt",
    ):
        assert name in r.output
    assert r.output.count("OK") == 6
    assert "round trip" in r.output


def test_doctor_names_a_dead_device_and_exits_nonzero(emulated, tmp_path):
    path, _ = emulated
    text = path.read_text()
    import re

    dead = tmp_path / "dead.toml"
    dead.write_text(
        re.sub(r'(\[robots\.epuck\][^\[]*url = )"[^"]*"', r'\1"tcp://127.0.0.1:9"', text)
    )
    r = CliRunner().invoke(main, ["doctor", "--config", str(dead)])
    assert r.exit_code == 1
    assert "FAIL" in r.output and "tcp://127.0.0.1:9" in r.output
    assert r.output.count("OK") == 5


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emulate_stops_every_emulator_on_ctrl_c_or_kill(tmp_path, sig):
    config = small_config(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "emulate", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        urls = {}
        for line in proc.stdout:  # type: ignore[union-attr]
            key, _, value = line.partition("=")
            urls[key.strip()] = value.strip().strip('"')
            if key.strip() == "camera.url":
                break
        host, port = urls["tilt.url"].removeprefix("tcp://").rsplit(":", 1)
        socket.create_connection((host, int(port)), timeout=5).close()  # the firmware is up
        proc.send_signal(sig)
        assert proc.wait(timeout=20) == 0  # a clean shutdown, not death by signal
    finally:
        if proc.poll() is None:
            proc.kill()
    with pytest.raises(OSError):  # ...and gone with rig emulate: nothing left behind
        socket.create_connection((host, int(port)), timeout=5).close()


def test_the_real_rig_example_emulates_whole(tmp_path):
    # examples/rig.toml's ZED-Mini keeps the left eye of a side-by-side frame: the
    # replay must be side by side too, or `rig doctor` fails the camera.
    cfg = load_config(ROOT / "examples" / "rig.toml")
    with EmulatedRig(cfg, tmp_path, replay_frames=4) as em:
        path = tmp_path / "emulated.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        r = CliRunner().invoke(main, ["doctor", "--config", str(path), "--only", "camera"])
    assert r.exit_code == 0, r.output
    assert "OK   camera" in r.output
