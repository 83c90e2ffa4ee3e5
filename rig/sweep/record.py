"""The record step: what a sweep writes to its session, channel by channel.

Everything goes through the recorder (a thread, or a process of its own), so writing
never waits on the disk (docs/session-format.md documents each channel)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict
from typing import Any, Protocol

import numpy as np

from rig.clock import Clock
from rig.devices import Frame, Light, LightSwitch
from rig.lighting.schedule import FrameLight
from rig.session import channels as ch
from rig.sweep.steps import Snapshot

TruthFn = Callable[[int], Mapping[str, Any]]


class Sink(Protocol):
    """Where the record step writes: the Recorder, or the Recorder teed to a live view."""

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None: ...

    def image(self, seq: int, t: float, image: np.ndarray) -> None: ...


class SessionLog:
    def __init__(
        self,
        recorder: Sink,
        clock: Clock,
        robot_name: str,
        robot_kind: str,
        height_at_zero_mm: float,
        truth: TruthFn | None = None,
    ) -> None:
        self.recorder = recorder
        self.clock = clock
        self.robot_name = robot_name
        self.robot_kind = robot_kind
        self.height_at_zero_mm = height_at_zero_mm
        self.truth = truth

    def event(self, kind: str, message: str) -> None:
        t = self.clock.now()
        self.recorder.message(ch.EVENT, t, {"t": t, "kind": kind, "message": message})

    def light(self, t: float, light: Light, latency_s: float) -> None:
        self.recorder.message(ch.LIGHTS, t, {"t": t, "light": light.value, "latency_s": latency_s})

    def switch(self, sw: LightSwitch, latency_s: float) -> None:
        self.light(sw.t, sw.light, latency_s)

    def light_estimate(
        self,
        t: float,
        latency_s: float,
        jitter_s: float,
        period_s: float,
        *,
        measured_s: object = None,
        samples: object = 0,
        spill_rate: object = 0.0,
        **_: object,
    ) -> None:
        """The light scheduler's current estimate (docs/session-format.md)."""
        self.recorder.message(
            ch.LIGHT_ESTIMATE,
            t,
            {
                "t": t,
                "latency_s": latency_s,
                "jitter_s": jitter_s,
                "period_s": period_s,
                "measured_s": measured_s,
                "samples": samples,
                "spill_rate": spill_rate,
            },
        )

    def frame(self, frame: Frame, light: FrameLight, snap: Snapshot) -> None:
        """One frame with the device states seen beside it (states first, so a
        reader meets them before the frame they belong to)."""
        rs, pose, gs = snap.robot, snap.pose, snap.guide
        rec = self.recorder
        rec.message(
            ch.ROBOT,
            rs.t,
            {
                "t": rs.t,
                "robot": self.robot_name,
                "kind": self.robot_kind,
                "left_mm": rs.left_mm,
                "right_mm": rs.right_mm,
                "left_mm_s": rs.left_mm_s,
                "right_mm_s": rs.right_mm_s,
                "x_mm": pose.x_mm,
                "y_mm": pose.y_mm,
                "heading_deg": pose.heading_deg,
                "battery_v": rs.battery_v,
            },
        )
        rec.message(
            ch.GUIDE,
            gs.t,
            {
                "t": gs.t,
                "z_mm": gs.z_mm,
                "camera_height_mm": self.height_at_zero_mm + gs.z_mm,
                "status": gs.status,
            },
        )
        if snap.tilt is not None:
            rec.message(ch.TILT, snap.tilt.t, asdict(snap.tilt))
        rec.message(
            ch.FRAME,
            frame.t,
            {
                "seq": frame.seq,
                "t": frame.t,
                "exposure_s": frame.exposure_s,
                "readout_s": frame.readout_s,
                "width": frame.image.shape[1],
                "height": frame.image.shape[0],
                "light": light.label,
                "light_source": light.source,
                "light_reason": light.reason,
                "dropped_before": light.dropped_before,
            },
        )
        rec.image(frame.seq, frame.t, frame.image)
        if self.truth is not None:
            rec.message(ch.TRUTH, frame.t, self.truth(frame.seq))
