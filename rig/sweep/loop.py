"""The capture loop. The camera sets the pace; each iteration is one frame:

    read frame → label its light → snapshot the device states → record → advance

`advance` updates the motion programs (latest-wins commands) and tells the light
control that a frame was read, so it can request the next switch. Nothing in the
loop waits on a robot; recording happens on the recorder's thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from rig.config import Dish, RigConfig, RobotConfig
from rig.coverage import Figures
from rig.devices import Light
from rig.rig import Rig
from rig.session.recorder import Recorder
from rig.session.writer import SessionWriter
from rig.sweep.lights import FrameLockedLights, LightControl
from rig.sweep.metadata import session_metadata
from rig.sweep.motion import MotionProgram
from rig.sweep.record import SessionLog, Sink
from rig.sweep.steps import Progress, label_frame, take_snapshot

if TYPE_CHECKING:
    from rig.sweep.live import LiveView

ProgressFn = Callable[[Progress], None]


@dataclass
class SweepResult:
    path: str
    progress: Progress
    stopped_by: str  # "limit" | "coverage" | "interrupt" | "error: ..."
    safe_stop_problems: list[str]
    images_bytes: int = 0
    figures: Figures | None = None  # the sweep's estimate of the coverage figures


@dataclass
class Capture:
    """The pieces one iteration of the loop works with."""

    rig: Rig
    lights: LightControl
    motion: MotionProgram
    log: SessionLog
    progress: Progress
    t_start: float = 0.0

    def step(self, index: int) -> None:
        """Capture frame number `index` of this sweep."""
        clock = self.rig.clock
        frame = self.rig.camera.read()
        light = label_frame(frame, self.lights.switches)
        snap = take_snapshot(self.rig, self.motion.odometry)
        self.log.frame(frame, light, snap)
        self.progress.count(light.label)
        if self.motion.observe(light.label, snap.pose, snap.guide.z_mm, snap.tilt):
            self.progress.unique = self.motion.estimate.unique
            self.progress.figures = self.motion.estimate.count.figures()
        self.motion.update(clock.now(), snap.pose, snap.guide.z_mm)
        self.progress.coverage = self.motion.estimate.count.path.fraction
        self.progress.t_elapsed = clock.now() - self.t_start
        self.lights.after_frame(index, frame)

    def run(
        self,
        frames: int | None,
        seconds: float | None,
        stop: threading.Event | None,
        progress: ProgressFn | None,
        until_coverage: float | None = None,
    ) -> str:
        """Step until a limit, the dataset coverage `until_coverage` or `stop`; returns
        what ended it."""
        clock = self.rig.clock
        self.t_start = clock.now()
        i = 0
        while True:
            if frames is not None and i >= frames:
                return "limit"
            if seconds is not None and clock.now() - self.t_start >= seconds:
                return "limit"
            if stop is not None and stop.is_set():
                return "interrupt"
            if until_coverage is not None and self.motion.estimate.count.dataset >= until_coverage:
                return "coverage"
            self.step(i)
            i += 1
            if progress is not None:
                progress(self.progress)


def run_sweep(
    rig: Rig,
    cfg: RigConfig,
    dish: Dish,
    robot: RobotConfig,
    out: str | Path,
    *,
    frames: int | None = None,
    seconds: float | None = None,
    sim: bool = False,
    stop: threading.Event | None = None,
    progress: ProgressFn | None = None,
    live: LiveView | None = None,
    until_coverage: float | None = None,
) -> SweepResult:
    """Run one sweep and leave a valid session at `out`, whatever happens.
    Ctrl-C (KeyboardInterrupt) or `stop` ends it cleanly; other errors are
    recorded in the session, the rig is stopped safely, then the error is raised."""
    if frames is None and seconds is None and until_coverage is None:
        raise ValueError("give frames, seconds or until_coverage")
    writer = SessionWriter(out, flush_every_s=cfg.sweep.flush_every_s, profile="rig")
    seed = cfg.sim.seed if sim else None
    for name, values in session_metadata(cfg, dish, robot, sim, seed, rig.tilt is not None).items():
        writer.metadata(name, values)
    recorder = Recorder(writer, cfg.camera.jpeg_quality)
    latency_s = cfg.lights.latency_ms / 1e3
    motion = MotionProgram(cfg, dish, robot, rig, rig.robot.axle_mm)
    # a live view gets what the recorder gets, offered without blocking (rig.sweep.live)
    sink: Sink = recorder if live is None else live.tee(recorder, writer.epoch_ns, motion.grid)
    log = SessionLog(
        sink,
        rig.clock,
        robot.name,
        robot.kind,
        cfg.guide.height_at_zero_mm,
        truth=getattr(rig.camera, "truth_message", None),
    )
    lights = FrameLockedLights(
        rig.lights, cfg.lights.every_n_frames, latency_s, lambda sw: log.switch(sw, latency_s)
    )
    capture = Capture(rig, lights, motion, log, Progress())
    stopped_by = "limit"
    error: BaseException | None = None
    try:
        capture.motion.start()
        log.event("start", f"dish {dish.name} on {robot.name} ({robot.kind})")
        lights.begin()
        stopped_by = capture.run(frames, seconds, stop, progress, until_coverage)
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    except BaseException as e:
        stopped_by = f"error: {type(e).__name__}: {e}"
        error = e
    finally:
        problems = rig.safe_stop()
        _end_session(log, lights, stopped_by, problems)
        recorder.close()
    if progress is not None:
        progress(capture.progress)
    result = SweepResult(
        str(out),
        capture.progress,
        stopped_by,
        problems,
        recorder.bytes_images,
        motion.estimate.count.figures(),
    )
    if error is not None:
        raise error
    return result


def _end_session(
    log: SessionLog, lights: LightControl, stopped_by: str, problems: list[str]
) -> None:
    """The last records: lights off, why the sweep stopped, what the safe stop
    could not do. Best effort: a failing recorder must not hide the first error."""
    try:
        lights.close()
        log.light(log.clock.now(), Light.OFF, lights.switches.latency_s)
        log.event("stop", stopped_by)
        for p in problems:
            log.event("safe_stop_failed", p)
    except Exception:
        pass
