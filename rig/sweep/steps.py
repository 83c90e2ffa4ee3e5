"""The capture loop's steps, each small enough to read and test alone:

    read frame → label its light → snapshot the device states → record → advance

`Snapshot` and `Progress` are the records passed between them."""

from __future__ import annotations

from dataclasses import dataclass, field

from rig.coverage import Figures
from rig.devices import Frame, GuideState, RobotState, TiltState
from rig.lighting.schedule import FrameLight, SwitchLog
from rig.rig import Rig
from rig.robots.kinematics import Odometry, Pose
from rig.session import channels as ch


@dataclass(frozen=True)
class Snapshot:
    """Every device's latest state right after a frame was read (states are
    snapshots kept by the drivers: taking them never waits on a device)."""

    robot: RobotState
    pose: Pose  # dead-reckoned from the robot's wheel odometry
    guide: GuideState
    tilt: TiltState | None


@dataclass
class Progress:
    frames: int = 0
    pairs: int = 0
    coverage: float = 0.0  # path coverage (rig.coverage), of the sweep's own path
    unique: int = 0  # pairs the sweep expects `rig annotate` to keep (rig.coverage.UniqueRule)
    figures: Figures | None = None  # the sweep's estimate of the coverage figures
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


def take_snapshot(rig: Rig, odometry: Odometry) -> Snapshot:
    rs = rig.robot.state()
    pose = odometry.update(rs.left_mm, rs.right_mm)
    gs = rig.guide.state()
    ts = rig.tilt.state() if rig.tilt is not None else None
    return Snapshot(rs, pose, gs, ts)
