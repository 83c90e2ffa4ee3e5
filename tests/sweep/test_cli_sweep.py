import os
import signal
import subprocess
import sys
import time

from click.testing import CliRunner

from rig.cli import main
from rig.session import SessionReader
from rig.session import channels as ch
from tests.simrig import small_config


def test_sweep_cli_records_and_reports(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "s.mcap"
    r = CliRunner().invoke(
        main,
        [
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            "sauce-dish",
            "--frames",
            "30",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "recorded 30 frames" in r.output
    assert "0 frames dropped by the camera" in r.output
    assert f"session: {out}" in r.output
    assert SessionReader(out).topics_present()[ch.IMAGE] == 30
    # refuses to overwrite without --force
    r = CliRunner().invoke(
        main,
        [
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            "sauce-dish",
            "--frames",
            "3",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code != 0 and "--force" in r.output


def test_sweep_cli_bad_input_is_a_clear_error(tmp_path):
    cfg = small_config(tmp_path)
    runner = CliRunner()
    r = runner.invoke(
        main, ["sweep", "--sim", "--config", str(cfg), "--dish", "teapot", "--out", "x.mcap"]
    )
    assert r.exit_code == 1 and "no dish named 'teapot'" in r.output
    r = runner.invoke(
        main,
        [
            "sweep",
            "--sim",
            "--config",
            str(tmp_path / "none.toml"),
            "--dish",
            "a",
            "--out",
            "x.mcap",
        ],
    )
    assert r.exit_code == 1 and "file not found" in r.output
    # an e-puck cannot carry a 480 g plate
    r = runner.invoke(
        main,
        [
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            "dinner-plate",
            "--robot",
            "epuck",
            "--out",
            str(tmp_path / "p.mcap"),
        ],
    )
    assert r.exit_code != 0 and "payload" in r.output
    # real devices are not configured: says which key and what to do
    r = runner.invoke(
        main,
        ["sweep", "--config", str(cfg), "--dish", "sauce-dish", "--out", str(tmp_path / "r.mcap")],
    )
    assert r.exit_code == 1 and "robots.epuck.url" in r.output and "--sim" in r.output


def test_sweep_as_a_real_process_stops_safely_on_sigint(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "long.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rig.cli",
            "sweep",
            "--sim",
            "--config",
            str(cfg),
            "--dish",
            "soup-bowl",
            "--frames",
            "100000",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 200_000):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert "stopped by Ctrl-C" in stdout
    r = SessionReader(out)
    n = r.topics_present()[ch.IMAGE]
    assert n > 0 and not r.status.truncated
    assert [e.data["kind"] for e in r.records([ch.EVENT])][-1] == "stop"
