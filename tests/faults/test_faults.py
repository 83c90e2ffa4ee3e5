"""Faults injected from outside into a real-time sweep with the real drivers,
every emulator in its own process (see harness.py). Bounds are generous; the
figures are printed by benchmarks/bench_faults.py."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rig.session import SessionReader
from tests.faults.harness import Outcome, render_camera, run_scenario

pytestmark = pytest.mark.slow

STOP_BOUND_S = 1.5  # measured ~0.02 s (guardian) to ~0.4 s (a stale device), see the benchmark


@pytest.fixture(scope="module")
def replay(tmp_path_factory: pytest.TempPathFactory) -> str:
    return render_camera(tmp_path_factory.mktemp("camera"))


def _run(tmp_path: Path, replay: str, kind: str, target: str, fault: str) -> Outcome:
    return run_scenario(tmp_path, replay, kind, target, fault)


def _frames_before_fault_present(o: Outcome, margin_s: float = 0.0) -> None:
    """Every frame seen before the fault is in the session, except those the
    sweep itself reported not recording (outage resume events say how many)."""
    before = [f for f in o.frames if f["t"] < o.t_fault - margin_s]
    assert before, "no frame recorded before the fault"
    assert o.unaccounted_before(o.t_fault - margin_s) == 0, [f["seq"] for f in before]


@pytest.mark.parametrize("kind", ["epuck2", "khepera4"])
def test_kill9_of_the_sweep_the_guardian_stops_the_robot(tmp_path, replay, kind):
    o = _run(tmp_path, replay, kind, "sweep", "kill9")
    assert o.rc == -9
    assert o.stop_s is not None and o.stop_s < STOP_BOUND_S, o.stderr
    steps = {(g["device"], g["step"]): g["ok"] for g in o.guardian}
    assert steps[(f"robot {'epuck' if kind == 'epuck2' else 'khepera'}", "stop")] is True
    assert steps[("guide", "hold")] is True and steps[("lights", "off")] is True
    # the crashed session: everything flushed up to shortly before the kill is there
    _frames_before_fault_present(o, margin_s=1.0)
    # ... and `rig recover` brings the guardian's steps in as events
    whole = tmp_path / "whole.mcap"
    r = subprocess.run(
        [sys.executable, "-m", "rig.cli", "recover", str(o.session), str(whole)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    events = [m.data for m in SessionReader(whole).records(["/sweep/event"])]
    guardian = [e for e in events if e["kind"] == "guardian"]
    assert any("stop confirmed" in e["message"] for e in guardian)


@pytest.mark.parametrize("fault,status", [("hup", 129), ("term2", 143)])
def test_signals_stop_safely_and_end_the_session_whole(tmp_path, replay, fault, status):
    o = _run(tmp_path, replay, "khepera4", "sweep", fault)
    assert o.rc == status, o.stderr
    name = "SIGHUP" if fault == "hup" else "SIGTERM"
    assert f"stopped by {name}" in o.stdout
    assert "the rig was stopped: every safe-stop step confirmed" in o.stderr
    if fault == "term2":
        assert "ignored: already stopping safely" in o.stderr
    assert o.stop_s is not None and o.stop_s < STOP_BOUND_S
    assert not SessionReader(o.session).status.truncated  # footer and all
    assert o.events[-1]["kind"] == "stop" and name in o.events[-1]["message"]
    assert o.guardian == []  # disarmed after a confirmed stop
    _frames_before_fault_present(o)


def _kinds_after_fault(o: Outcome) -> list[str]:
    return [e["kind"] for e in o.events if e["t"] >= o.t_fault]


def _outage_active_at_fault(o: Outcome) -> bool:
    """An outage of another device (a camera hiccup on a loaded machine) that was
    still going at the fault takes the new one in, without a second event."""
    state = False
    for e in o.events:
        if e["t"] >= o.t_fault:
            break
        if e["kind"] in ("outage", "resume"):
            state = e["kind"] == "outage"
    return state


DEVICE_CASES = [
    ("epuck2", "robot"),
    ("khepera4", "robot"),
    ("epuck2", "guide"),
    ("khepera4", "tilt"),
]


@pytest.mark.parametrize("kind,device", DEVICE_CASES)
def test_a_killed_device_pauses_and_the_sweep_exits_naming_it(tmp_path, replay, kind, device):
    o = _run(tmp_path, replay, kind, device, "kill")
    assert o.rc == 1, o.stderr
    assert f"{device} unhealthy" in o.stderr
    after = _kinds_after_fault(o)
    assert "resume" not in after
    assert "outage" in after or _outage_active_at_fault(o)
    assert (
        "the rig was stopped: every safe-stop step confirmed" not in o.stderr or device == "robot"
    )
    if device != "robot":  # the robot itself was paused in time
        assert o.stop_s is not None and o.stop_s < STOP_BOUND_S
    _frames_before_fault_present(o)


@pytest.mark.parametrize("kind,device", DEVICE_CASES)
def test_a_restarted_device_is_reconnected_and_the_sweep_resumes(tmp_path, replay, kind, device):
    o = _run(tmp_path, replay, kind, device, "restart")
    assert o.rc == 0, o.stderr
    kinds = _kinds_after_fault(o)
    assert "outage" in kinds or _outage_active_at_fault(o)
    assert "resume" in kinds
    if device in ("robot", "guide"):
        assert "reconnect" in kinds
        assert kinds.index("reconnect") < kinds.index("resume")
    resume = next(e for e in o.events if e["kind"] == "resume" and e["t"] >= o.t_fault)
    assert "coverage path resumed at waypoint" in resume["message"]
    assert [f for f in o.frames if f["t"] > resume["t"]], "nothing recorded after the resume"
    _frames_before_fault_present(o)


@pytest.mark.parametrize("kind,device", DEVICE_CASES)
def test_a_frozen_device_is_noticed_and_never_recorded_stale(tmp_path, replay, kind, device):
    o = _run(tmp_path, replay, kind, device, "freeze")
    assert o.rc == 1, o.stderr
    assert f"{device} unhealthy" in o.stderr
    # noticed within its limit (0.3-0.5 s) plus a frame plus load: nothing recorded
    # later, beside the frozen state
    assert not [f for f in o.frames if f["t"] > o.t_fault + 1.5]
    assert "outage" in _kinds_after_fault(o) or _outage_active_at_fault(o)
    if device != "robot":
        assert o.stop_s is not None and o.stop_s < STOP_BOUND_S
    _frames_before_fault_present(o)


def test_kill9_of_rig_robot_drive_the_guardian_stops_the_robot(tmp_path):
    import time

    from tests.faults.harness import Emulator, stop_time, wait_moving

    log = tmp_path / "motion.jsonl"
    emu = Emulator(
        ["khepera4", "--link", str(tmp_path / "kh4"), "--motion-log", str(log)], tmp_path
    )
    url = emu.start()
    try:
        args = ["robot", "drive", "--kind", "khepera4", "--url", url, "--left", "50"]
        drive = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", *args, "--right", "-50", "--seconds", "60"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_moving(log, 30)
        t_kill = time.monotonic()
        drive.kill()
        drive.communicate(timeout=30)
        deadline = time.monotonic() + 10
        while stop_time(log, t_kill) is None and time.monotonic() < deadline:
            time.sleep(0.02)
        stop = stop_time(log, t_kill)
        assert stop is not None and stop < STOP_BOUND_S
    finally:
        emu.stop()
