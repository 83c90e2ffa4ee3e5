"""Emulated devices on loopback, so the whole rig runs with its real drivers and
no hardware: e-puck2 (Wi-Fi packets on TCP), kh4server (pty), GRBL (pty), the
tilt firmware itself (TCP, fake servos and IMU), the USB hub (the fake pyusb
backend) and a camera rendering the emulated rig in real time.

The emulators share one twin world (rig.twin): the wheel speeds the robot
emulator is sent move the dish (with the `[sim]` wheel slip, if any), GRBL's
carriage sets the camera height, the tilt firmware's fake servos tilt the
platform, and the camera (`twin://`) renders that world at its fps, each frame
lit row by row by emulated LEDs that watch the fake hub's port power (with the
`[sim]` LED latency and jitter). So a sweep's tracker sees the dish where the
emulated robot put it, exactly as on a rig. `camera="replay"` keeps the older
camera instead: frames pre-rendered along a coverage path, replayed from files.
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rig.config import RigConfig
from rig.twin.feeds import feed_guide, feed_robot


@dataclass
class EmulatedRig:
    cfg: RigConfig
    workdir: Path
    replay_frames: int = 120  # camera="replay" only
    separate: bool = False  # each robot and guide emulator in a process of its own
    dish: str | None = None  # the dish in the twin world (default: the catalog's first)
    truth: Path | None = None  # the twin camera appends each frame's truth here
    camera: str = "twin"  # or "replay"
    twin: Any = None  # a TwinPublisher to the twin world's process (camera="twin")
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
        twin_url = self._start_world() if self.camera == "twin" else None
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
            if self.twin is not None:
                feed_robot(r.kind, emu.model, self.twin, r.name)
        from rig.guide.setup import plan

        g = cfg.guide
        # The board as `rig guide setup` would leave it, so the emulated rig matches
        # its config; without homing at connect, homing off (z counts from the bottom).
        settings = {p.number: p.value for p in plan(g, {})}
        if not g.home_on_connect:
            settings.update({22: 0.0, 20: 0.0})
        if self.separate:
            self._start_processes(settings, twin_url)
        else:
            start = 0.0 if g.home_on_connect else -g.travel_mm
            grbl = GrblEmulator(settings, start_z_mm=start)
            if self.twin is not None:
                feed_guide(grbl, self.twin)
            grbl.start()
            self._stack.callback(grbl.close)
            self.urls["guide.url"] = grbl.url
        if cfg.tilt is not None:
            tilt = TiltEmulator(
                log_path=self.workdir / "tiltfw.log",
                on_plant=self.twin.tilt if self.twin is not None else None,
            )
            self.urls["tilt.url"] = tilt.start()
            self._stack.callback(tilt.stop)
            if tilt._proc is not None:
                self.pids["tilt.url"] = tilt._proc.pid
        self.urls["lights.url"] = "fakehub://1-1"
        if twin_url is not None:
            self.urls["camera.url"] = twin_url
        else:
            self.urls["camera.url"] = self._render_replay()

    def _start_world(self) -> str:
        """The twin world's server in a process of its own (`python -m rig.twin`), and
        a publisher to it for the emulators of this process; returns its URL."""
        import subprocess
        import sys

        from rig.twin.bus import TwinPublisher

        argv = [sys.executable, "-m", "rig.twin", "--config", str(Path(self.cfg.path).resolve())]
        argv += ["--exit-on-stdin-eof"]
        if self.dish:
            argv += ["--dish", self.dish]
        if self.truth is not None:
            argv += ["--truth", str(Path(self.truth).resolve())]
        proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self._stack.callback(_terminate, proc)
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        if not url.startswith("twin://"):
            raise RuntimeError("the twin world did not start (see its message above)")
        self.pids["camera.url"] = proc.pid
        self.twin = TwinPublisher(url)
        self._stack.callback(self.twin.close)
        return url

    def _start_processes(self, grbl_settings: dict[int, float], twin_url: str | None) -> None:
        """`python -m rig.emulate_proc` per robot and for the guide, ptys behind
        stable symlinks in the work folder, so each can be killed, frozen and
        restarted at the same URL; each reports to the twin world's server."""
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
        for r in self.cfg.robots:
            jobs[f"robots.{r.name}.url"] += ["--name", r.name]
        if twin_url is not None:
            for argv in jobs.values():
                argv += ["--twin", twin_url]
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
    """Frames of the twin world driven along a coverage path, rendered twice into
    `workdir/camera`, once under white light and once under UV (same seed, same
    commands: the same scenes). The replay camera blends them row by row by the
    emulated LEDs on the fake hub, with the LEDs' latency and jitter of `[sim]`
    (led_latency_ms, led_jitter_ms, defaulting to `[lights]`), so what the sweep's
    switching does shows in the images, mixed frames included. Returns the
    `file://` camera URL."""
    from rig.devices import Light
    from rig.rig import open_sim_rig
    from rig.robots.coverage import WaypointFollower, coverage_path, reachable
    from rig.robots.kinematics import BODY_RADIUS_MM
    from rig.robots.select import choose_robot
    from rig.sim.world import LightEvent

    dish = cfg.catalog.dishes[0]
    robot = choose_robot(dish, cfg.robots)
    n = frames + frames % 2  # even, so the loop keeps the phase
    dirs = {}
    for light in (Light.WHITE, Light.UV):
        sim = open_sim_rig(cfg, dish, robot, use_tilt=False)
        world = sim.sim
        area = reachable(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        follow = WaypointFollower(coverage_path(area, 40.0), robot.speed_mm_s, world.axle_mm)
        out = workdir / "camera" / light.value
        out.mkdir(parents=True, exist_ok=True)
        world.light_events[:] = [LightEvent(-1e9, light)]  # this light only
        for i in range(n):
            image = sim.camera.read().image
            if cfg.camera.zed_left_eye:  # a ZED streams both eyes side by side; left is kept
                image = np.hstack([image, image])
            cv2.imwrite(str(out / f"{i:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
            sim.robot.set_wheel_speeds(*follow.command(world.pose))
        sim.close()
        dirs[light] = out
    s, li = cfg.sim, cfg.lights
    lat = li.latency_ms if s.led_latency_ms is None else s.led_latency_ms
    jit = li.jitter_ms if s.led_jitter_ms is None else s.led_jitter_ms
    return (
        f"file://{dirs[Light.WHITE]}/*.jpg?pace=1&loop=1&uv={dirs[Light.UV]}/*.jpg"
        f"&led_latency_ms={lat:g}&led_jitter_ms={jit:g}"
    )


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
