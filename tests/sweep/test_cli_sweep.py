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


def _until(tmp_path, *cap):
    out = tmp_path / "s.mcap"
    args = ["sweep", "--sim", "--config", str(small_config(tmp_path)), "--dish", "sauce-dish"]
    return CliRunner().invoke(main, [*args, "--until-coverage", "0.99", *cap, "--out", str(out)])


def test_until_coverage_without_a_cap_stops_at_the_default_one(tmp_path, monkeypatch):
    """Without --seconds or --frames a sweep whose coverage never reaches the target
    (0.99 in a few seconds: never) stops at the documented default cap, says so, says
    what is missing and exits non-zero, instead of driving until someone stops it."""
    import rig.cli.sweep as cli_sweep

    helps = " ".join(CliRunner().invoke(cli_sweep.sweep, ["--help"]).output.split())
    assert f"{cli_sweep.COVERAGE_CAP_S:g} s of rig time when neither is given" in helps
    monkeypatch.setattr(cli_sweep, "COVERAGE_CAP_S", 2.0)
    r = _until(tmp_path)
    assert r.exit_code == cli_sweep.EXIT_COVERAGE_SHORT == 3, r.output
    assert "capped at 2 s of rig time" in r.output
    assert "is short of 99 %; still missing: " in r.output
    assert "in 2.0 s of rig time" in r.output


def test_until_coverage_short_at_a_given_cap_exits_non_zero(tmp_path):
    r = _until(tmp_path, "--seconds", "2")
    assert r.exit_code == 3, r.output
    assert "is short of 99 %" in r.output and "capped at" not in r.output


def test_until_coverage_short_as_a_real_process_exits_3(tmp_path):
    """The status a script sees (sys.exit through click's standalone main, not only
    CliRunner's exit_code), after the line of what is missing, with a valid session."""
    out = tmp_path / "s.mcap"
    cfg = small_config(tmp_path)
    args = ["sweep", "--sim", "--config", str(cfg), "--dish", "sauce-dish", "--out", str(out)]
    p = subprocess.run(
        [sys.executable, "-m", "rig.cli", *args, "--until-coverage", "0.99", "--seconds", "2"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 3, p.stdout + p.stderr
    assert "is short of 99 %" in p.stdout
    assert "Traceback" not in p.stderr
    r = SessionReader(out)
    assert r.topics_present()[ch.IMAGE] > 0 and not r.status.truncated


def test_the_exit_status_of_a_short_sweep_is_in_its_help_and_docs():
    from pathlib import Path

    import rig.cli.sweep as cli_sweep

    code = cli_sweep.EXIT_COVERAGE_SHORT
    helps = " ".join(CliRunner().invoke(main, ["sweep", "--help"]).output.split())
    assert f"{code} when its cap stopped a sweep --until-coverage short" in helps
    assert f"prints what is missing and exits {code}." in helps
    doc = Path(__file__).resolve().parents[2] / "docs" / "coverage.md"
    assert f"short of the coverage asked exits {code}," in " ".join(doc.read_text().split())
