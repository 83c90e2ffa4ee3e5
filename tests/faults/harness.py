"""Fault injection from outside the process: every emulator runs in a process of
its own (`python -m rig.emulate_proc`, the tilt firmware itself), `rig sweep`
runs as a real process with its real drivers, and faults are signals sent to
either. Shared by tests/faults and benchmarks/bench_faults.py."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.config import load_config
from rig.emulate import render_replay, rewrite_urls
from rig.session import SessionReader
from rig.session import channels as ch
from rig.tiltplatform.emulator import TiltEmulator
from tests.simrig import sim_config

ROOT = Path(__file__).resolve().parents[2]
DISH = {"epuck2": "sauce-dish", "khepera4": "soup-bowl"}


@dataclass
class Emulator:
    """One emulator process; kill / freeze / thaw / restart at the same URL."""

    argv: list[str]
    workdir: Path
    proc: subprocess.Popen[str] | None = None
    url: str = ""

    def start(self) -> str:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.emulate_proc", *self.argv],
            stdout=subprocess.PIPE,
            text=True,
            cwd=self.workdir,
            env=env,
        )
        assert self.proc.stdout is not None
        self.url = self.proc.stdout.readline().strip()
        if not self.url:
            raise RuntimeError(f"emulator {self.argv} did not start")
        if "--port" not in self.argv and self.url.startswith("tcp://"):
            self.argv += ["--port", self.url.rsplit(":", 1)[1]]  # restarts reuse it
        return self.url

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.pid, signal.SIGCONT)
            self.proc.kill()
            self.proc.wait()

    def freeze(self) -> None:
        os.kill(self.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.kill(self.pid, signal.SIGCONT)

    def restart(self) -> None:
        self.kill()
        self.start()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.pid, signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@dataclass
class Tilt:
    """The tilt firmware (already a process of its own)."""

    emu: TiltEmulator
    url: str = ""

    @property
    def pid(self) -> int:
        proc = self.emu._proc
        assert proc is not None
        return proc.pid

    def start(self) -> str:
        if self.url:  # a restart: the same port
            self.emu = TiltEmulator(port=int(self.url.rsplit(":", 1)[1]))
        self.url = self.emu.start()
        return self.url

    def kill(self) -> None:
        os.kill(self.pid, signal.SIGCONT)
        os.kill(self.pid, signal.SIGKILL)
        self.emu.stop()

    def freeze(self) -> None:
        os.kill(self.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.kill(self.pid, signal.SIGCONT)

    def restart(self) -> None:
        self.kill()
        self.start()

    def stop(self) -> None:
        with contextlib.suppress(OSError, AssertionError):
            os.kill(self.pid, signal.SIGCONT)
        self.emu.stop()


@dataclass
class FaultRig:
    """Emulators for one robot kind (+ the guide, + the tilt for the Khepera), a
    camera replay and a config pointing at them."""

    workdir: Path
    kind: str  # "epuck2" | "khepera4"
    replay: str  # file:// camera URL (rendered once, shared)
    reconnect_s: float = 3.0
    devices: dict[str, Any] = field(default_factory=dict)
    config: Path | None = None

    def start(self) -> FaultRig:
        w = self.workdir
        robot_log = w / "robot-motion.jsonl"
        robot_argv = ["--motion-log", str(robot_log)]
        if self.kind == "khepera4":
            robot_argv = ["khepera4", "--link", str(w / "kh4"), *robot_argv]
        else:
            robot_argv = ["epuck2", *robot_argv]
        cfg_path = sim_config(
            w / "cfg",
            sections={
                "sweep": {"reconnect_s": self.reconnect_s, "flush_every_s": 0.2},
                "guide": {"home_on_connect": False},
                # a loaded CI machine delays a replayed frame now and then: not the fault
                "health": {"camera_periods": 10},
            },
        )
        cfg = load_config(cfg_path)
        g = cfg.guide
        self.devices["robot"] = Emulator(robot_argv, w)
        from rig.guide.setup import plan

        settings = [f"--set={p.number}={p.value}" for p in plan(g, {})]
        self.devices["guide"] = Emulator(["grbl", "--link", str(w / "grbl"), *settings], w)
        self.devices["guide"].argv.append("--no-homing")
        if self.kind == "khepera4":
            self.devices["tilt"] = Tilt(TiltEmulator())
        urls = {}
        for name, dev in self.devices.items():
            urls[name] = dev.start()
        robot_name = next(r.name for r in cfg.robots if r.kind == self.kind)
        keys = {f"robots.{robot_name}.url": urls["robot"], "guide.url": urls["guide"]}
        if "tilt" in urls:
            keys["tilt.url"] = urls["tilt"]
        keys["lights.url"] = "fakehub://1-1"
        keys["camera.url"] = self.replay
        self.config = w / "emulated.toml"
        self.config.write_text(rewrite_urls(cfg.raw_toml, keys, catalog=cfg.catalog.path))
        return self

    @property
    def robot_log(self) -> Path:
        return self.workdir / "robot-motion.jsonl"

    def sweep(self, out: Path, seconds: float) -> subprocess.Popen[str]:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rig.cli",
                "sweep",
                "--config",
                str(self.config),
                "--dish",
                DISH[self.kind],
                "--seconds",
                str(seconds),
                "--out",
                str(out),
                "--force",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,  # a HUP or TERM for it alone, like a terminal's
        )

    def stop(self) -> None:
        for dev in self.devices.values():
            dev.stop()


def render_camera(workdir: Path, frames: int = 40) -> str:
    cfg = load_config(sim_config(workdir / "replay-cfg"))
    return render_replay(cfg, workdir, frames)


def wait_for_frames(out: Path, proc: subprocess.Popen[str], n: int, timeout_s: float) -> None:
    """Until the sweep has flushed `n` frames to its session (it is recording)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"sweep ended early: {proc.communicate()}")
        if out.exists() and len(frames_of(out)) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"no {n} frames in {out} within {timeout_s} s")


def frames_of(out: Path) -> list[dict[str, Any]]:
    try:
        return [m.data for m in SessionReader(out).records([ch.FRAME])]
    except Exception:
        return []


def events_of(out: Path) -> list[dict[str, Any]]:
    return [m.data for m in SessionReader(out).records([ch.EVENT])]


def stream_of(out: Path) -> list[tuple[str, dict[str, Any]]]:
    """Frame records and events in file order (the order the sweep wrote them)."""
    try:
        return [(m.topic, m.data) for m in SessionReader(out).records([ch.FRAME, ch.EVENT])]
    except Exception:
        return []


NOT_RECORDED = re.compile(r"(\d+) frames not recorded")


def skipped_in_span(stream: list[tuple[str, dict[str, Any]]], before_t: float) -> int:
    """Frames the sweep reported not recording (each `resume` event's count, for
    outages resumed before `before_t`) that lie inside the seq span of the frames
    recorded before `before_t`. An outage that began before any frame was recorded
    (a device stale from the sweep's first frame) skipped frames before the first
    recorded one: the span starts after them, so they are not missing from it and
    must not be subtracted again."""
    n = 0
    recorded = False  # a frame was recorded before the outage now open began
    counts = False
    for topic, d in stream:
        if topic == ch.FRAME:
            recorded = True
        elif d["kind"] == "outage":
            counts = recorded
        elif d["kind"] == "resume" and d["t"] < before_t and counts:
            m = NOT_RECORDED.search(d["message"])
            if m is None:
                raise AssertionError(f"a resume event without its count: {d['message']!r}")
            n += int(m.group(1))
    return n


def unaccounted(stream: list[tuple[str, dict[str, Any]]], before_t: float) -> int:
    """Frames missing from the seq span of those recorded before `before_t` that the
    sweep does not account for (0 when nothing was lost silently): neither outage
    events' counts nor the frame records' own `dropped_before` (frames the camera
    lost before that one, a loaded machine's replay falling behind) explain them."""
    frames = [d for topic, d in stream if topic == ch.FRAME and d["t"] < before_t]
    if not frames:
        return 0
    seqs = [d["seq"] for d in frames]
    dropped = sum(int(d.get("dropped_before") or 0) for d in frames[1:])
    return seqs[-1] - seqs[0] + 1 - len(seqs) - skipped_in_span(stream, before_t) - dropped


def robot_moving(log: Path) -> bool:
    lines = log.read_text().splitlines() if log.exists() else []
    if not lines:
        return False
    last = json.loads(lines[-1])
    return (last["left"], last["right"]) != (0, 0)


def stop_time(log: Path, after: float) -> float | None:
    """Seconds from `after` to the first wheel stop the robot emulator saw."""
    for line in log.read_text().splitlines():
        c = json.loads(line)
        if c["t"] >= after and (c["left"], c["right"]) == (0, 0):
            return float(c["t"] - after)
    return None


def wait_moving(log: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if robot_moving(log):
            return
        time.sleep(0.02)
    raise AssertionError("the robot never started moving")


@dataclass
class Outcome:
    """What one fault did, as seen from outside."""

    kind: str
    target: str  # "sweep" or a device: "robot", "guide", "tilt"
    fault: str  # "kill9", "hup", "term2", "kill", "freeze", "restart"
    rc: int
    stdout: str
    stderr: str
    t_fault: float
    stop_s: float | None  # fault → the robot emulator's first stop after it
    session: Path
    events: list[dict[str, Any]]
    frames: list[dict[str, Any]]
    guardian: list[dict[str, Any]]
    stream: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # frames + events

    def kinds(self) -> list[str]:
        return [e["kind"] for e in self.events]

    def skipped_before(self, t: float) -> int:
        """Frames the sweep reported not recording between its first recorded frame
        and t (rig.sweep.outage): see `skipped_in_span`."""
        return skipped_in_span(self.stream, t)

    def unaccounted_before(self, t: float) -> int:
        """Frames missing from the seq span recorded before t that no event explains."""
        return unaccounted(self.stream, t)


SWEEP_FAULTS = ("kill9", "hup", "term2")
DEVICE_FAULTS = ("kill", "freeze", "restart")


def run_scenario(
    workdir: Path,
    replay: str,
    kind: str,
    target: str,
    fault: str,
    seconds: float = 8.0,  # long enough that a fault at ~2-4 s is judged before the end
    fault_after_s: float = 1.0,
    down_s: float = 1.0,
) -> Outcome:
    """Start the emulators and a sweep, inject `fault` into `target` once the robot
    has driven for `fault_after_s`, let the sweep end, and collect what happened."""
    from rig.guardian.events import read_guardian_log

    # a restart must fit in the reconnect window even on a loaded machine
    rig = FaultRig(workdir, kind, replay, reconnect_s=5.0 if fault == "restart" else 2.5).start()
    try:
        out = workdir / "s.mcap"
        proc = rig.sweep(out, seconds)
        wait_moving(rig.robot_log, 30)
        time.sleep(fault_after_s)
        t_fault = time.monotonic()
        if target == "sweep":
            if fault == "kill9":
                proc.kill()
            elif fault == "hup":
                proc.send_signal(signal.SIGHUP)
            else:  # two TERMs and a HUP, 30-100 ms apart: none may cut the close short
                proc.send_signal(signal.SIGTERM)
                time.sleep(0.05)
                proc.send_signal(signal.SIGTERM)
                time.sleep(0.03)
                proc.send_signal(signal.SIGHUP)
        else:
            dev = rig.devices[target]
            if fault == "kill":
                dev.kill()
            elif fault == "freeze":
                dev.freeze()
            else:
                dev.kill()
                time.sleep(down_s)
                dev.start()
        stdout, stderr = proc.communicate(timeout=60)
        time.sleep(0.3)  # the guardian may still be writing
        stop = stop_time(rig.robot_log, t_fault)
        guardian = read_guardian_log(out)
    finally:
        rig.stop()
    return Outcome(
        kind,
        target,
        fault,
        proc.returncode,
        stdout,
        stderr,
        t_fault,
        stop,
        out,
        events_of(out) if out.exists() else [],
        frames_of(out),
        guardian,
        stream_of(out) if out.exists() else [],
    )
