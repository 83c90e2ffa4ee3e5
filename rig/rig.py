"""A Rig: the opened devices of one sweep, and the safe stop every exit path takes."""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rig.clock import Clock, SimClock, SystemClock, sim_epoch_ns
from rig.config import ConfigError, Dish, RigConfig, RobotConfig
from rig.devices import (
    Camera,
    DeviceError,
    Light,
    Lights,
    LinearGuide,
    MobileRobot,
    TiltPlatform,
)

log = logging.getLogger(__name__)


@dataclass
class Rig:
    clock: Clock
    robot: MobileRobot
    guide: LinearGuide
    lights: Lights
    camera: Camera
    tilt: TiltPlatform | None = None
    sim: Any = None  # the TwinWorld when simulated
    closed: bool = field(default=False, init=False)

    def safe_stop(self) -> list[str]:
        """Stop robots, level the tilt, lights off, hold the guide. Each step is tried
        even if an earlier one fails, and each must be confirmed by the device (a
        command only queued is not a stop); returns what failed or stayed
        unconfirmed, for the session log and the exit status."""
        problems: list[str] = []
        steps: list[tuple[str, Callable[[], object]]] = [
            ("robot stop", self._stop_robot),
            ("tilt level", self._level_tilt),
            ("lights off", self._lights_off),
            ("guide hold", self.guide.hold),
        ]
        for name, fn in steps:
            try:
                fn()
            except Exception as e:  # safety path: never let one failure skip the rest
                problems.append(f"{name}: {type(e).__name__}: {e}")
                log.error("safe stop: %s failed: %s", name, e)
        return problems

    def _stop_robot(self, timeout_s: float = 1.0) -> None:
        """Stop, then wait for a state observed after the stop that reports zero
        speeds: the robot answered with the stop in effect."""
        t_req = self.clock.now()
        self.robot.stop()
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.robot.state()
            if st.t >= t_req and st.left_mm_s == 0 and st.right_mm_s == 0:
                return
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"robot {self.robot.name!r}: stop not confirmed within {timeout_s:g} s "
                    f"(last state {self.clock.now() - st.t:.2f} s old, speeds "
                    f"{st.left_mm_s:g}, {st.right_mm_s:g} mm/s)"
                )
            time.sleep(0.01)

    def _level_tilt(self, timeout_s: float = 1.0) -> None:
        """Level, then wait for a state observed after the request that commands
        zero tilt: the platform took the command (it then slews at its own rate)."""
        if self.tilt is None:
            return
        t_req = self.clock.now()
        self.tilt.level()
        deadline = time.monotonic() + timeout_s
        while True:
            if getattr(self.tilt, "connected", True) is False:
                raise DeviceError(
                    "tilt: level not confirmed, the firmware is not connected "
                    "(its own watchdog levels it once the controller falls silent)"
                )
            st = self.tilt.state()
            if st.t >= t_req and st.commanded_tilt_deg == 0:
                return
            if time.monotonic() > deadline:
                raise DeviceError(
                    f"tilt: level not confirmed within {timeout_s:g} s (it reports "
                    f"{st.commanded_tilt_deg:g} degrees commanded, "
                    f"{self.clock.now() - st.t:.2f} s ago)"
                )
            time.sleep(0.01)

    def _lights_off(self) -> None:
        self.lights.set(Light.OFF)
        if self.lights.current() != Light.OFF:
            raise DeviceError(f"lights: still {self.lights.current().value} after switching off")

    def close(self) -> list[str]:
        if self.closed:
            return []
        self.closed = True
        problems = self.safe_stop()
        devices: list[tuple[str, Any]] = [
            ("robot", self.robot),
            ("tilt", self.tilt),
            ("lights", self.lights),
            ("guide", self.guide),
            ("camera", self.camera),
        ]
        for name, dev in devices:
            if dev is None:
                continue
            try:
                dev.close()
            except Exception as e:
                problems.append(f"{name} close: {type(e).__name__}: {e}")
        return problems


def open_sim_rig(cfg: RigConfig, dish: Dish, robot: RobotConfig, use_tilt: bool) -> Rig:
    from rig.sim.devices import SimCamera, SimGuide, SimLights, SimRobot, SimTilt
    from rig.sim.world import TwinWorld

    clock = SimClock(epoch_ns=sim_epoch_ns(cfg.sim.seed))
    world = TwinWorld(cfg, dish, robot, clock, use_tilt=use_tilt)
    return Rig(
        clock=clock,
        robot=SimRobot(world),
        guide=SimGuide(world),
        lights=SimLights(world),
        camera=SimCamera(world),
        tilt=SimTilt(world) if world.has_tilt else None,
        sim=world,
    )


# kind -> module providing open_*(cfg, clock); drivers import their hardware stacks lazily
_OPENERS = {
    "epuck2": ("rig.robots.epuck2", "open_robot"),
    "khepera4": ("rig.robots.khepera4", "open_robot"),
    "guide": ("rig.guide", "open_guide"),
    "lights": ("rig.lighting", "open_lights"),
    "camera": ("rig.camera", "open_camera"),
    "tilt": ("rig.tiltplatform", "open_tilt"),
}


def _opener(kind: str) -> Callable[..., Any]:
    module, attr = _OPENERS[kind]
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError("", kind, f"no driver available for {kind}: {e}") from None


def open_device(kind: str, cfg: Any, clock: Clock) -> Any:
    """Open one device by kind ("epuck2", "khepera4", "guide", "lights", "camera", "tilt")."""
    return _opener(kind)(cfg, clock)


def open_real_rig(cfg: RigConfig, robot: RobotConfig, use_tilt: bool) -> Rig:
    """Open every device by its URL. Whatever opened is closed again if a later one fails."""
    clock = SystemClock()
    for key, url in (
        (f"robots.{robot.name}.url", robot.url),
        ("guide.url", cfg.guide.url),
        ("lights.url", cfg.lights.url),
        ("camera.url", cfg.camera.url),
    ):
        if url == "sim":
            raise ConfigError(cfg.path, key, "is 'sim': run with --sim, or give the device's URL")
    opened: list[Any] = []
    try:
        robot_dev = _opener(robot.kind)(robot, clock)
        opened.append(robot_dev)
        guide = _opener("guide")(cfg.guide, clock)
        opened.append(guide)
        lights = _opener("lights")(cfg.lights, clock)
        opened.append(lights)
        camera = _opener("camera")(cfg.camera, clock)
        opened.append(camera)
        if hasattr(camera, "watch_lights"):  # an emulated camera sees the emulated LEDs
            camera.watch_lights(lights)
        tilt = None
        if use_tilt and robot.has_tilt and cfg.tilt is not None:
            tilt = _opener("tilt")(cfg.tilt, clock)
            opened.append(tilt)
    except BaseException:
        for dev in reversed(opened):
            try:
                dev.close()
            except Exception as e:
                log.error("closing %r after a failed open: %s", dev, e)
        raise
    return Rig(clock, robot_dev, guide, lights, camera, tilt)
