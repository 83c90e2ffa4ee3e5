"""Emulated devices on loopback, so the whole rig runs with its real drivers and
no hardware: e-puck2 (Wi-Fi packets on TCP), kh4server (pty), GRBL (pty), the
tilt firmware itself (TCP, fake servos and IMU), the USB hub (the fake pyusb
backend) and a camera replaying simulated frames in real time.

The camera replay alternates white/UV frames in the same phase as the sweep's
light schedule (frame 0 white); it shows the twin world driven along the
coverage path, not the emulated robot, so it exercises the capture path and
annotation but does not close the loop between robot and image.
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from rig.config import RigConfig


@dataclass
class EmulatedRig:
    cfg: RigConfig
    workdir: Path
    replay_frames: int = 120
    separate: bool = False  # each robot and guide emulator in a process of its own
    urls: dict[str, str] = field(default_factory=dict)  # config key -> URL
    pids: dict[str, int] = field(default_factory=dict)  # config key -> emulator process
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)

    def start(self) -> dict[str, str]:
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self.urls

    def _start(self) -> None:
        from rig.guide.emulator import GrblEmulator
        from rig.robots.epuck2.emulator import Epuck2Emulator
        from rig.robots.khepera4.emulator import Kh4Emulator
        from rig.tiltplatform.emulator import TiltEmulator

        cfg = self.cfg
        for r in cfg.robots:
            if self.separate:
                break
            if r.kind == "epuck2":
                emu: Any = Epuck2Emulator()
                self._stack.callback(emu.close)
                self.urls[f"robots.{r.name}.url"] = emu.serve_tcp()
            else:
                emu = Kh4Emulator()
                self._stack.callback(emu.close)
                self.urls[f"robots.{r.name}.url"] = emu.serve_pty()
        from rig.guide.setup import plan

        g = cfg.guide
        # The board as `rig guide setup` would leave it, so the emulated rig matches
        # its config; without homing at connect, homing off (z counts from the bottom).
        settings = {p.number: p.value for p in plan(g, {})}
        if not g.home_on_connect:
            settings.update({22: 0.0, 20: 0.0})
        if self.separate:
            self._start_processes(settings)
        else:
            start = 0.0 if g.home_on_connect else -g.travel_mm
            grbl = GrblEmulator(settings, start_z_mm=start).start()
            self._stack.callback(grbl.close)
            self.urls["guide.url"] = grbl.url
        if cfg.tilt is not None:
            tilt = TiltEmulator(log_path=self.workdir / "tiltfw.log")
            self.urls["tilt.url"] = tilt.start()
            self._stack.callback(tilt.stop)
            if tilt._proc is not None:
                self.pids["tilt.url"] = tilt._proc.pid
        self.urls["lights.url"] = "fakehub://1-1"
        self.urls["camera.url"] = self._render_replay()

    def _start_processes(self, grbl_settings: dict[int, float]) -> None:
        """`python -m rig.emulate_proc` per robot and for the guide, ptys behind
        stable symlinks in the work folder, so each can be killed, frozen and
        restarted at the same URL."""
        import subprocess
        import sys

        g = self.cfg.guide
        jobs: dict[str, list[str]] = {}
        for r in self.cfg.robots:
            link = ["--link", str(self.workdir / r.name)] if r.kind == "khepera4" else []
            jobs[f"robots.{r.name}.url"] = [r.kind, *link]
        grbl = ["grbl", "--link", str(self.workdir / "grbl")]
        grbl += [f"--set={n}={v}" for n, v in grbl_settings.items()]
        jobs["guide.url"] = grbl + ([] if g.home_on_connect else ["--no-homing"])
        for key, argv in jobs.items():
            proc = subprocess.Popen(
                [sys.executable, "-m", "rig.emulate_proc", *argv],
                stdout=subprocess.PIPE,
                text=True,
            )
            self._stack.callback(_terminate, proc)
            assert proc.stdout is not None
            url = proc.stdout.readline().strip()
            if not url:
                raise RuntimeError(f"the {key.removesuffix('.url')} emulator did not start")
            self.urls[key] = url
            self.pids[key] = proc.pid

    def _render_replay(self) -> str:
        return render_replay(self.cfg, self.workdir, self.replay_frames)

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> EmulatedRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _terminate(proc: Any) -> None:
    import os
    import signal

    with contextlib.suppress(OSError):
        os.kill(proc.pid, signal.SIGCONT)  # a frozen one must hear the TERM
    proc.terminate()
    try:
        proc.wait(5)
    except Exception:
        proc.kill()
        proc.wait()


def render_replay(cfg: RigConfig, workdir: Path, frames: int) -> str:
    """Render frames of the twin world, alternating white/UV like the sweep's
    schedule, into `workdir/camera`; returns the `file://` camera URL replaying them."""
    from rig.lighting.schedule import scheduled_light
    from rig.rig import open_sim_rig
    from rig.robots.coverage import WaypointFollower, coverage_path, reachable
    from rig.robots.kinematics import BODY_RADIUS_MM
    from rig.robots.select import choose_robot

    dish = cfg.catalog.dishes[0]
    robot = choose_robot(dish, cfg.robots)
    sim = open_sim_rig(cfg, dish, robot, use_tilt=False)
    world = sim.sim
    area = reachable(
        cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
    )
    follow = WaypointFollower(coverage_path(area, 40.0), robot.speed_mm_s, world.axle_mm)
    out = workdir / "camera"
    out.mkdir(parents=True, exist_ok=True)
    n = frames + frames % 2  # even, so the loop keeps the phase
    sim.lights.set(scheduled_light(0, cfg.lights.every_n_frames))
    for i in range(n):
        frame = sim.camera.read()
        cv2.imwrite(str(out / f"{i:06d}.jpg"), frame.image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        sim.robot.set_wheel_speeds(*follow.command(world.pose))
        sim.lights.set(scheduled_light(i + 1, cfg.lights.every_n_frames))
    sim.close()
    return f"file://{out}/*.jpg?pace=1&loop=1"


def rewrite_urls(toml_text: str, urls: dict[str, str], catalog: str | None = None) -> str:
    """The same rig.toml with each device's `url` replaced (keys like `robots.epuck.url`).
    Line-based so comments and layout stay as the user wrote them."""
    section = ""
    out = []
    for line in toml_text.splitlines(keepends=True):
        m = re.match(r"\s*\[([^\[\]]+)\]\s*(#.*)?$", line)
        if m:
            section = m.group(1).strip()
        km = re.match(r"(\s*)(url|catalog)(\s*=\s*)([\"'])[^\"']*\4(.*)$", line, re.S)
        if km:
            key = f"{section}.{km.group(2)}"
            new = urls.get(key) if km.group(2) == "url" else (catalog if section == "rig" else None)
            if new is not None:
                line = f'{km.group(1)}{km.group(2)}{km.group(3)}"{new}"{km.group(5)}'
        out.append(line)
    return "".join(out)
