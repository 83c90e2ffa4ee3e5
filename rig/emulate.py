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
import numpy as np

from rig.config import RigConfig


@dataclass
class EmulatedRig:
    cfg: RigConfig
    workdir: Path
    replay_frames: int = 120
    urls: dict[str, str] = field(default_factory=dict)  # config key -> URL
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
        grbl = GrblEmulator(settings, start_z_mm=0.0 if g.home_on_connect else -g.travel_mm).start()
        self._stack.callback(grbl.close)
        self.urls["guide.url"] = grbl.url
        if cfg.tilt is not None:
            tilt = TiltEmulator(log_path=self.workdir / "tiltfw.log")
            self.urls["tilt.url"] = tilt.start()
            self._stack.callback(tilt.stop)
        self.urls["lights.url"] = "fakehub://1-1"
        self.urls["camera.url"] = self._render_replay()

    def _render_replay(self) -> str:
        """Frames of the twin world, alternating white/UV like the sweep's schedule."""
        from rig.lighting.schedule import scheduled_light
        from rig.rig import open_sim_rig
        from rig.robots.coverage import WaypointFollower, coverage_path, reachable
        from rig.robots.kinematics import BODY_RADIUS_MM
        from rig.robots.select import choose_robot

        cfg = self.cfg
        dish = cfg.catalog.dishes[0]
        robot = choose_robot(dish, cfg.robots)
        sim = open_sim_rig(cfg, dish, robot, use_tilt=False)
        world = sim.sim
        area = reachable(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        follow = WaypointFollower(coverage_path(area, 40.0), robot.speed_mm_s, world.axle_mm)
        out = self.workdir / "camera"
        out.mkdir(parents=True, exist_ok=True)
        n = self.replay_frames + self.replay_frames % 2  # even, so the loop keeps the phase
        sim.lights.set(scheduled_light(0, cfg.lights.every_n_frames))
        for i in range(n):
            image = sim.camera.read().image
            if cfg.camera.zed_left_eye:  # a ZED streams both eyes side by side; left is kept
                image = np.hstack([image, image])
            cv2.imwrite(str(out / f"{i:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
            sim.robot.set_wheel_speeds(*follow.command(world.pose))
            sim.lights.set(scheduled_light(i + 1, cfg.lights.every_n_frames))
        sim.close()
        return f"file://{out}/*.jpg?pace=1&loop=1"

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> EmulatedRig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
