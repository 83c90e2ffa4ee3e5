"""The health step: is every device's latest state young enough to record?

Health is data. Every state carries the clock time it was observed; its age at
the snapshot is compared with that device's limit ([health] in rig.toml:
robot 0.3 s, guide 0.5 s, tilt 0.5 s, camera 3 frame periods by default). A
device whose state could not be read at all (its link failed) is unhealthy at
once. This is the only place that decides; the drivers only report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import RigConfig
from rig.devices import Frame
from rig.sweep.steps import Snapshot


@dataclass(frozen=True)
class Limits:
    """Largest state age per device, seconds."""

    robot_s: float = 0.3
    guide_s: float = 0.5
    tilt_s: float = 0.5
    camera_s: float = 0.1

    @staticmethod
    def from_config(cfg: RigConfig) -> Limits:
        h = cfg.health
        return Limits(h.robot_s, h.guide_s, h.tilt_s, h.camera_periods / cfg.camera.fps)

    def of(self, device: str) -> float:
        return {
            "robot": self.robot_s,
            "guide": self.guide_s,
            "tilt": self.tilt_s,
            "camera": self.camera_s,
        }[device]


@dataclass(frozen=True)
class DeviceHealth:
    device: str  # "robot" | "guide" | "tilt" | "camera"
    age_s: float
    limit_s: float
    error: str | None = None  # its state could not be read: why

    @property
    def healthy(self) -> bool:
        return self.error is None and math.isfinite(self.age_s) and self.age_s <= self.limit_s

    def describe(self) -> str:
        why = f": {self.error}" if self.error else ""
        return f"{self.device} state {self.age_s:.3f} s old (limit {self.limit_s:.3g} s){why}"


@dataclass(frozen=True)
class Verdict:
    devices: tuple[DeviceHealth, ...]

    @property
    def unhealthy(self) -> tuple[DeviceHealth, ...]:
        return tuple(d for d in self.devices if not d.healthy)

    @property
    def healthy(self) -> bool:
        return not self.unhealthy

    def of(self, device: str) -> DeviceHealth | None:
        return next((d for d in self.devices if d.device == device), None)


class HealthCheck:
    """Judges each snapshot. The camera's age is the larger of how old the frame
    is and how long it came after the previous one (a camera that stalled and
    then delivers a fresh frame still stalled)."""

    def __init__(self, limits: Limits) -> None:
        self.limits = limits
        self._prev_frame_t: float | None = None

    def judge(self, frame: Frame, snap: Snapshot) -> Verdict:
        devices = [
            DeviceHealth(name, age, self.limits.of(name), snap.errors.get(name))
            for name, age in snap.ages().items()
        ]
        gap = 0.0 if self._prev_frame_t is None else frame.t - self._prev_frame_t
        self._prev_frame_t = frame.t
        devices.append(DeviceHealth("camera", max(snap.t - frame.t, gap), self.limits.camera_s))
        return Verdict(tuple(devices))
