"""The physical state of the emulated rig, in real time (CLOCK_MONOTONIC).

One `rig.sim.world.TwinWorld` holds it, so the kinematics, the guard rails, the
wheel slip of `[sim] wheel_slip` and the dish's placement on its robot are
exactly the simulator's; only who moves it differs. Here the emulators do:
each reports a change of what it physically drives, stamped with the monotonic
time it happened, and the world is integrated up to that time before the
change takes effect. The camera reads the state at the middle of each
exposure. Every method is thread-safe (emulator threads and the server's
connections call them concurrently).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rig.clock import SimClock
from rig.config import Dish, RigConfig, RobotConfig
from rig.sim.world import TwinWorld


class TwinSink(Protocol):
    """What emulators report to the twin world (in process: LiveWorld itself;
    from another process: rig.twin.bus.TwinPublisher)."""

    def wheels(self, robot: str, t: float, left_mm_s: float, right_mm_s: float) -> None: ...

    def guide(self, t: float, z_mm: float) -> None: ...

    def tilt(self, t: float, tilt_deg: float, direction_deg: float, heave_mm: float) -> None: ...


@dataclass(frozen=True)
class WorldState:
    """Where everything is at `t`: what the camera needs to render a frame."""

    t: float
    x_mm: float  # dish centre (the robot's), platform frame
    y_mm: float
    heading_deg: float  # the carrier robot's
    dish_z_mm: float
    dish_yaw_deg: float
    tilt_deg: float  # of the dish in the platform frame (the platform turns with the robot)
    tilt_direction_deg: float
    camera_height_mm: float
    left_mm_s: float
    right_mm_s: float
    ink_hidden: bool

    def as_dict(self) -> dict[str, float | bool]:
        return dict(self.__dict__)

    @staticmethod
    def from_dict(d: dict[str, object]) -> WorldState:
        return WorldState(**{k: d[k] for k in WorldState.__dataclass_fields__})  # type: ignore[arg-type]


class LiveWorld:
    def __init__(
        self,
        cfg: RigConfig,
        dish: Dish,
        robot: RobotConfig,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.dish = dish
        self.robot = robot  # the one carrying the dish; other robots move nothing seen
        self._now = now
        # TwinWorld takes its start time from a clock; it is advanced by explicit times
        self.world = TwinWorld(cfg, dish, robot, SimClock(now()), use_tilt=True)
        self.world.renderer.close()  # the camera renders, in its own process
        self._base_z = self.world.dish_z
        self._lock = threading.Lock()
        self.updates = {"wheels": 0, "guide": 0, "tilt": 0}

    def _advance(self, t: float) -> None:
        self.world.advance(max(t, self.world.t))

    def wheels(self, robot: str, t: float, left_mm_s: float, right_mm_s: float) -> None:
        if robot != self.robot.name:
            return
        with self._lock:
            self._advance(t)
            self.world.wheel_cmd = (float(left_mm_s), float(right_mm_s))
            self.updates["wheels"] += 1

    def guide(self, t: float, z_mm: float) -> None:
        """The carriage's physical height above its lowest point, mm."""
        with self._lock:
            self._advance(t)
            self.world.guide_z = self.world.guide_target = float(z_mm)
            self.updates["guide"] += 1

    def tilt(self, t: float, tilt_deg: float, direction_deg: float, heave_mm: float) -> None:
        """The platform's true pose (the fake servos' horns through the linkage)."""
        w = self.world
        if not w.has_tilt:
            return  # the dish does not ride on the tilt platform
        with self._lock:
            self._advance(t)
            phi = math.radians(direction_deg)
            vec = np.array([tilt_deg * math.cos(phi), -tilt_deg * math.sin(phi)])
            w.tilt_vec, w.tilt_target = vec, vec.copy()
            w.dish_z = self._base_z + float(heave_mm)
            self.updates["tilt"] += 1

    def state(self, t: float | None = None) -> WorldState:
        w = self.world
        with self._lock:
            self._advance(self._now() if t is None else t)
            pose = w.dish_pose()
            return WorldState(
                t=w.t,
                x_mm=pose.x_mm,
                y_mm=pose.y_mm,
                heading_deg=math.degrees(w.pose.heading_rad),
                dish_z_mm=pose.z_mm,
                dish_yaw_deg=math.degrees(pose.yaw_rad),
                tilt_deg=pose.tilt_deg,
                tilt_direction_deg=pose.tilt_direction_deg,
                camera_height_mm=w.camera_height_mm,
                left_mm_s=w.wheel_cmd[0],
                right_mm_s=w.wheel_cmd[1],
                ink_hidden=w.ink_hidden(w.t),
            )
