"""The capture loop's steps, each small enough to read and test alone:

    read frame → label its light → snapshot the device states → record → advance

`Snapshot` and `Progress` are the records passed between them."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

from rig.devices import DeviceError, Frame, GuideState, RobotState, TiltState
from rig.lighting.schedule import FrameLight, SwitchLog
from rig.rig import Rig
from rig.robots.kinematics import Odometry, Pose
from rig.session import channels as ch

T = TypeVar("T")


@dataclass(frozen=True)
class Snapshot:
    """Every device's latest state right after a frame was read (states are
    snapshots kept by the drivers: taking them never waits on a device)."""

    robot: RobotState
    pose: Pose  # dead-reckoned from the robot's wheel odometry
    guide: GuideState
    tilt: TiltState | None
    t: float = 0.0  # clock time it was taken: each state's age is t - state.t
    # devices whose state could not be read (a lost link): the last known state
    # stands in for it, and its age keeps growing
    errors: Mapping[str, str] = field(default_factory=dict)

    def ages(self) -> dict[str, float]:
        """Each device's state age in seconds, by device name."""
        ages = {"robot": self.t - self.robot.t, "guide": self.t - self.guide.t}
        if self.tilt is not None:
            ages["tilt"] = self.t - self.tilt.t
        return ages


@dataclass
class Progress:
    frames: int = 0
    pairs: int = 0
    coverage: float = 0.0
    by_light: dict[str, int] = field(default_factory=lambda: {k: 0 for k in ch.LIGHT_LABELS})
    t_elapsed: float = 0.0
    _prev_label: str | None = field(default=None, repr=False)

    def count(self, label: str) -> None:
        """Tally one frame; a white frame next to a UV frame makes a pair, and a
        frame belongs to one pair at most."""
        self.frames += 1
        self.by_light[label] += 1
        if {self._prev_label, label} == {"white", "uv"}:
            self.pairs += 1
            self._prev_label = None
        else:
            self._prev_label = label


def label_frame(frame: Frame, switches: SwitchLog) -> FrameLight:
    """The frame's light from the logged switch times and its exposure window."""
    return switches.label(frame.t, frame.exposure_s, frame.readout_s)


def take_snapshot(rig: Rig, odometry: Odometry, last: Snapshot | None = None) -> Snapshot:
    """The latest states. A device that cannot report (its link failed) is given its
    last known state, so it shows up as stale for the health step to decide on;
    with no earlier snapshot the error is raised."""
    errors: dict[str, str] = {}

    def read(name: str, fn: Callable[[], T], fallback: T | None) -> T:
        try:
            return fn()
        except DeviceError as e:
            if fallback is None:
                raise
            errors[name] = str(e)
            return fallback

    rs = read("robot", rig.robot.state, last.robot if last else None)
    if "robot" in errors and last is not None:
        pose = last.pose
    else:
        pose = odometry.update(rs.left_mm, rs.right_mm)
    gs = read("guide", rig.guide.state, last.guide if last else None)
    ts = None
    if rig.tilt is not None:
        ts = read("tilt", rig.tilt.state, last.tilt if last else None)
    return Snapshot(rs, pose, gs, ts, t=rig.clock.now(), errors=errors)
