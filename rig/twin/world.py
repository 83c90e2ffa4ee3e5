"""The physical state of the emulated rig, in real time (CLOCK_MONOTONIC).

One `rig.sim.world.TwinWorld` holds it, so the kinematics, the guard rails, the
wheel slip of `[sim] wheel_slip` and the dish's placement on its robot are
exactly the simulator's; only who moves it differs. Here the emulators do:
each reports a change of what it physically drives, stamped with the monotonic
time it happened, and the world is integrated up to that time before the
change takes effect. The camera reads the state at the middle of each
exposure. Every method is thread-safe (emulator threads and the server's
connections call them concurrently).

The world keeps its recent past (`HISTORY_S`, a state every `SNAPSHOT_S` and at
every change), so a state asked for a moment already passed is that moment's,
not the present's: on a loaded machine the camera's sensor wakes late while
the guide's reports (every 10 ms while it moves) and the robots' have already
carried the world on, and a frame stamped with its exposure must show the dish
where it was then, as a real sensor's would.
"""

from __future__ import annotations

import math
import threading
import time
from bisect import bisect_right
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from rig.clock import SimClock
from rig.config import Dish, RigConfig, RobotConfig
from rig.sim.world import TwinWorld

HISTORY_S = 2.0  # how far back a state can be asked for
SNAPSHOT_S = 0.005  # the kept states' spacing while the world moves on by itself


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
        self._times: deque[float] = deque()
        self._kept: deque[WorldState] = deque()
        self._keep()

    def _advance(self, t: float) -> None:
        w = self.world
        while w.t < t - 1e-12:
            w.advance(min(t, w.t + SNAPSHOT_S))
            self._keep()

    def _keep(self) -> None:
        """Remember the state now (called after every step and every change)."""
        s = self._now_state()
        times, kept = self._times, self._kept
        if times and times[-1] == s.t:  # a change at the same moment: the newer holds
            kept[-1] = s
        else:
            times.append(s.t)
            kept.append(s)
        while times and times[0] < s.t - HISTORY_S:
            times.popleft()
            kept.popleft()

    def _past(self, t: float) -> WorldState:
        """The state at `t` before the present, between the two kept states around it
        (the world's motion is smooth over a few ms; what changes at a report, the
        wheel speeds, is the earlier state's until the change)."""
        times, kept = self._times, self._kept
        i = bisect_right(times, t)
        if i == 0:
            return replace(kept[0], t=t) if kept else self._now_state()
        a = kept[i - 1]
        if i == len(kept) or times[i] == times[i - 1]:
            return replace(a, t=t)
        b = kept[i]
        f = (t - a.t) / (b.t - a.t)
        return _between(a, b, f, t, self.world.ink_hidden(t))

    def wheels(self, robot: str, t: float, left_mm_s: float, right_mm_s: float) -> None:
        if robot != self.robot.name:
            return
        with self._lock:
            self._advance(t)
            self.world.wheel_cmd = (float(left_mm_s), float(right_mm_s))
            self.updates["wheels"] += 1
            self._keep()

    def guide(self, t: float, z_mm: float) -> None:
        """The carriage's physical height above its lowest point, mm."""
        with self._lock:
            self._advance(t)
            self.world.guide_z = self.world.guide_target = float(z_mm)
            self.updates["guide"] += 1
            self._keep()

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
            self._keep()

    def state(self, t: float | None = None) -> WorldState:
        """Where everything is at `t` (default: now); a `t` already passed gets that
        moment's state from the kept past."""
        with self._lock:
            t = self._now() if t is None else t
            if t < self.world.t:
                return self._past(t)
            self._advance(t)
            return self._now_state()

    def _now_state(self) -> WorldState:
        w = self.world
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


def _between(a: WorldState, b: WorldState, f: float, t: float, ink_hidden: bool) -> WorldState:
    """Linear between two close states; angles the short way round, the tilt as a
    vector (its direction is meaningless at zero tilt)."""

    def lin(x: float, y: float) -> float:
        return x + f * (y - x)

    def ang(x: float, y: float) -> float:
        return x + f * math.remainder(y - x, 360.0)

    def vec(s: WorldState) -> tuple[float, float]:
        r = math.radians(s.tilt_direction_deg)
        return s.tilt_deg * math.cos(r), s.tilt_deg * math.sin(r)

    (ax, ay), (bx, by) = vec(a), vec(b)
    vx, vy = lin(ax, bx), lin(ay, by)
    tilt = math.hypot(vx, vy)
    return WorldState(
        t=t,
        x_mm=lin(a.x_mm, b.x_mm),
        y_mm=lin(a.y_mm, b.y_mm),
        heading_deg=ang(a.heading_deg, b.heading_deg),
        dish_z_mm=lin(a.dish_z_mm, b.dish_z_mm),
        dish_yaw_deg=ang(a.dish_yaw_deg, b.dish_yaw_deg),
        tilt_deg=tilt,
        tilt_direction_deg=math.degrees(math.atan2(vy, vx)) % 360 if tilt > 1e-9 else 0.0,
        camera_height_mm=lin(a.camera_height_mm, b.camera_height_mm),
        left_mm_s=a.left_mm_s,
        right_mm_s=a.right_mm_s,
        ink_hidden=ink_hidden,
    )
