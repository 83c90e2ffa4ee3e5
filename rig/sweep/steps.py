"""The capture loop's steps, each small enough to read and test alone:

    read frame → label its light → snapshot the device states → record → advance

`Snapshot` and `Progress` are the records passed between them."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TypeVar

from rig.coverage import Figures
from rig.devices import DeviceError, Frame, GuideState, Light, RobotState, TiltState
from rig.lighting.rows import RowCheck, RowVerdict, row_means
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
    coverage: float = 0.0  # path coverage (rig.coverage), of the sweep's own path
    unique: int = 0  # pairs the sweep expects `rig annotate` to keep (rig.coverage.UniqueRule)
    figures: Figures | None = None  # the sweep's estimate of the coverage figures
    by_light: dict[str, int] = field(default_factory=lambda: {k: 0 for k in ch.LIGHT_LABELS})
    t_elapsed: float = 0.0
    dropped: int = 0  # frames the camera dropped (sequence or timestamp gaps)
    _prev_label: str | None = field(default=None, repr=False)

    def count(self, label: str, dropped_before: int = 0) -> None:
        """Tally one frame; a white frame next to a UV frame makes a pair, and a
        frame belongs to one pair at most (never across a dropped frame)."""
        self.frames += 1
        self.dropped += dropped_before
        if dropped_before:
            self._prev_label = None
        self.by_light[label] += 1
        if {self._prev_label, label} == {"white", "uv"}:
            self.pairs += 1
            self._prev_label = None
        else:
            self._prev_label = label


def label_frame(frame: Frame, switches: SwitchLog) -> FrameLight:
    """The frame's light from the logged switch times and its exposure window."""
    return switches.label(frame.t, frame.exposure_s, frame.readout_s)


_LIGHT_OF = {"white": Light.WHITE, "uv": Light.UV}


def combine_labels(
    frame: Frame, by_time: FrameLight, by_image: RowVerdict, dropped_before: int = 0
) -> FrameLight:
    """One label from both sources. Where they disagree the image wins (it saw the
    light; the timestamps only predict it) and the reason says so. A light change
    the image pinned down is passed on: it is a measurement of the latency."""
    edge_t = edge_light = None
    e = by_image.edge
    lit = (Light.WHITE, Light.UV)
    if e is not None and e.before in lit and e.after in lit and e.before != e.after:
        edge_t = e.time(frame.t, frame.exposure_s, frame.readout_s, frame.image.shape[0])
        edge_light = e.after
    precise = e is not None and e.precise
    if by_image.light == by_time.label:
        reason = f"{by_time.reason}; image agrees ({by_image.reason})"
        return FrameLight(
            by_time.label, reason, "switch_timestamps", dropped_before, edge_t, edge_light, precise
        )
    reason = f"image: {by_image.reason}; switch timestamps said {by_time.label} ({by_time.reason})"
    return FrameLight(by_image.light, reason, "image", dropped_before, edge_t, edge_light, precise)


class FrameLabeller:
    """The label step: switch timestamps and the image's row check, combined; pure
    frames both sources agree on become the row check's references."""

    def __init__(self, switches: SwitchLog, rows: RowCheck | None = None) -> None:
        self.switches = switches
        self.rows = rows

    def __call__(self, frame: Frame, dropped_before: int = 0) -> FrameLight:
        by_time = label_frame(frame, self.switches)
        if self.rows is None:
            return FrameLight(by_time.label, by_time.reason, dropped_before=dropped_before)
        means = row_means(frame.image)
        verdict = self.rows.check(means)
        out = combine_labels(frame, by_time, verdict, dropped_before)
        if out.label in _LIGHT_OF and out.source == "switch_timestamps":
            self.rows.reference(_LIGHT_OF[out.label], means)
        return out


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
