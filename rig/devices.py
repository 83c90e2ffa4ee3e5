"""The device interfaces the coordinator sees.

One small protocol per device kind. Real drivers, emulator-backed drivers and
the sim devices all implement these; `sweep` knows nothing else. Commands are
latest-wins and never block the capture loop for long; states are snapshots
stamped with the monotonic time they were observed (`t`, seconds).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class DeviceError(RuntimeError):
    """A device failed or misbehaved. The message names the device and its URL."""


class DeviceTimeout(DeviceError):
    """A device did not answer in time."""


class LimitError(ValueError):
    """A command was refused before sending because it is outside a limit."""


class Light(enum.StrEnum):
    OFF = "off"
    WHITE = "white"
    UV = "uv"


# --- mobile robots -------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotState:
    t: float
    left_mm: float  # continuous wheel odometry (wrap-free), mm travelled by each wheel
    right_mm: float
    left_mm_s: float  # last commanded wheel speeds
    right_mm_s: float
    battery_v: float | None = None


@runtime_checkable
class MobileRobot(Protocol):
    name: str
    kind: str  # "epuck2" | "khepera4"
    axle_mm: float
    max_speed_mm_s: float

    def set_wheel_speeds(self, left_mm_s: float, right_mm_s: float) -> None:
        """Latest wins; refreshing it feeds the PC-side dead-man."""
        ...

    def stop(self) -> None: ...

    def state(self) -> RobotState: ...

    def close(self) -> None:
        """Always stops the robot first."""
        ...


# --- tilt platform -------------------------------------------------------------------------


@dataclass(frozen=True)
class TiltState:
    t: float
    commanded_tilt_deg: float
    commanded_direction_deg: float
    measured_tilt_deg: float | None
    measured_direction_deg: float | None


@runtime_checkable
class TiltPlatform(Protocol):
    max_tilt_deg: float

    def set_tilt(
        self, tilt_deg: float, direction_deg: float, rate_dps: float | None = None
    ) -> None:
        """Tilt the dish by `tilt_deg` (0..max) sloping down towards azimuth `direction_deg`."""
        ...

    def level(self) -> None: ...

    def state(self) -> TiltState: ...

    def close(self) -> None:
        """Always levels first."""
        ...


# --- linear camera guide -------------------------------------------------------------------


@dataclass(frozen=True)
class GuideState:
    t: float
    z_mm: float  # guide position, 0..travel; camera height = height_at_zero + z
    status: str  # "Idle", "Run", "Hold", "Alarm", ...


@runtime_checkable
class LinearGuide(Protocol):
    travel_mm: float

    def move_to(self, z_mm: float, speed_mm_s: float | None = None) -> None:
        """Start an absolute move; returns once queued. Raises LimitError outside 0..travel."""
        ...

    def wait_idle(self, timeout_s: float) -> None: ...

    def state(self) -> GuideState: ...

    def hold(self) -> None:
        """Stop motion now and keep position."""
        ...

    def close(self) -> None:
        """Always holds first."""
        ...


# --- lights --------------------------------------------------------------------------------


@dataclass(frozen=True)
class LightSwitch:
    t: float  # monotonic time right after the switch request completed
    light: Light


@runtime_checkable
class Lights(Protocol):
    def set(self, light: Light) -> LightSwitch: ...

    def current(self) -> Light: ...

    def close(self) -> None:
        """Always switches off first."""
        ...


# --- camera --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Frame:
    seq: int
    t: float  # monotonic start of exposure of the first row
    exposure_s: float
    readout_s: float  # rolling shutter: row r starts exposing at t + r * readout_s / height
    image: np.ndarray  # BGR uint8, height x width x 3


@runtime_checkable
class Camera(Protocol):
    width: int
    height: int
    fps: float
    intrinsics: Intrinsics

    def read(self) -> Frame:
        """Block until the next frame; the camera sets the pace of a sweep."""
        ...

    def close(self) -> None: ...
