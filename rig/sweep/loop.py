"""The capture loop. The camera sets the pace; each iteration is one frame:

    read frame → label its light → snapshot the device states → record → advance

`advance` updates the motion programs (latest-wins commands) and tells the light
control that a frame was read, so it can request the next switch. Nothing in the
loop waits on a robot; recording happens on the recorder's thread (or process).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rig.config import Dish, RigConfig, RobotConfig
from rig.coverage import Figures
from rig.devices import Frame, Light
from rig.lighting.rows import RowCheck
from rig.rig import Rig
from rig.session.process import open_recorder
from rig.sweep.health import HealthCheck, Limits
from rig.sweep.lights import LightControl, choose_light_control
from rig.sweep.metadata import session_metadata
from rig.sweep.motion import MotionProgram
from rig.sweep.outage import CameraWatchdog, OutageControl, Reopener
from rig.sweep.record import SessionLog, Sink
from rig.sweep.steps import FrameLabeller, Progress, Snapshot, take_snapshot
from rig.sweep.tracking import StartedTracker, Tracking, counts_coverage, start_tracker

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
    light_warnings: list[str] = field(default_factory=list)
    figures: Figures | None = None  # the sweep's estimate of the coverage figures


class SweepFailed(RuntimeError):
    """The sweep ended on an error; `result` holds what was recorded and what the
    safe stop could not do, `__cause__` the error itself."""

    def __init__(self, result: SweepResult, cause: BaseException) -> None:
        super().__init__(str(cause))
        self.result = result


@dataclass
class Capture:
    """The pieces one iteration of the loop works with."""

    rig: Rig
    lights: LightControl
    motion: MotionProgram
    log: SessionLog
    progress: Progress
    label: FrameLabeller
    t_start: float = 0.0
    # the health step: may this frame be recorded with these states? (rig.sweep.outage)
    admit: Callable[[Frame, Snapshot], bool] | None = None
    last_snap: Snapshot | None = None
    tracking: Tracking | None = None  # None: steer by odometry alone

    def step(self, index: int) -> None:
        """Capture frame number `index` of this sweep."""
        clock = self.rig.clock
        frame = self.rig.camera.read()
        light = self.label(frame, self.lights.frame_read(frame))
        snap = take_snapshot(self.rig, self.motion.odometry, self.last_snap)
        self.last_snap = snap
        if self.admit is not None and not self.admit(frame, snap):
            return  # paused: nothing recorded beside a stale state, no motion
        self.log.frame(frame, light, snap)
        pose = snap.pose
        placed = True  # where the pose says (rig.sweep.tracking.counts_coverage)
        if self.tracking is not None:
            est = self.tracking.step(frame, light.label, snap)
            pose, placed = est.pose, counts_coverage(est)
        self.progress.count(light.label, light.dropped_before)
        if placed and self.motion.observe(light.label, pose, snap.guide.z_mm, snap.tilt):
            self.progress.unique = self.motion.estimate.unique
            self.progress.figures = self.motion.estimate.count.figures()
        self.motion.update(clock.now(), pose, snap.guide.z_mm)
        self.progress.coverage = self.motion.estimate.count.path.fraction
        self.progress.t_elapsed = clock.now() - self.t_start
        self.lights.after_frame(index, frame, light)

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
            # the target before the caps: a step that reaches it and uses up the cap
            # reached it (the CLI exits 3 only when a cap stopped it short)
            if until_coverage is not None and self.motion.estimate.count.dataset >= until_coverage:
                return "coverage"
            if frames is not None and i >= frames:
                return "limit"
            if seconds is not None and clock.now() - self.t_start >= seconds:
                return "limit"
            if stop is not None and stop.is_set():
                return "interrupt"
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
    stop_reason: Callable[[], str] | None = None,
    live: LiveView | None = None,
    track: bool = True,
    until_coverage: float | None = None,
) -> SweepResult:
    """Run one sweep and leave a valid session at `out`, whatever happens.
    Ctrl-C (KeyboardInterrupt) or `stop` ends it cleanly; other errors are
    recorded in the session, the rig is stopped safely, then SweepFailed is raised
    from the error. `stop_reason` says why `stop` was set (e.g. which signal)."""
    if frames is None and seconds is None and until_coverage is None:
        raise ValueError("give frames, seconds or until_coverage")
    # the tracker first: its process (simulated) boots while the recorder's does
    started = start_tracker(deterministic=sim) if track else None
    tracking: Tracking | None = None
    try:
        # simulated: recorded in a process of its own, beside the renderer (rig.session.process)
        recorder = open_recorder(
            out,
            cfg.camera.jpeg_quality,
            flush_every_s=cfg.sweep.flush_every_s,
            profile="rig",
            in_process=sim,
        )
    except BaseException:
        if started is not None:
            started.runner.close()
        raise
    try:  # a set-up that fails must not leave the recorder or the tracker (processes) running
        seed = cfg.sim.seed if sim else None
        for name, values in session_metadata(
            cfg, dish, robot, sim, seed, rig.tilt is not None
        ).items():
            recorder.metadata(name, values)
        motion = MotionProgram(cfg, dish, robot, rig, rig.robot.axle_mm)
        # a live view gets what the recorder gets, offered without blocking (rig.sweep.live)
        sink: Sink = (
            recorder if live is None else live.tee(recorder, recorder.epoch_ns, motion.grid)
        )
        log = SessionLog(
            sink,
            rig.clock,
            robot.name,
            robot.kind,
            cfg.guide.height_at_zero_mm,
            truth=getattr(rig.camera, "truth_message", None),
        )
        lights = choose_light_control(cfg, rig, log, realtime=not sim)
        capture = Capture(
            rig, lights, motion, log, Progress(), FrameLabeller(lights.switches, RowCheck())
        )
        if started is not None:
            tracking = _tracking(cfg, dish, robot, rig, motion, sink, sim, started)
        capture.tracking = tracking
        outage, watchdog = _health(cfg, robot, rig, capture, sim)
    except BaseException as e:
        # each is closed whatever the other does, and the set-up's error stays the one raised
        tracker_close = tracking.close if tracking is not None else None
        if tracker_close is None and started is not None:
            tracker_close = started.runner.close
        # both begun at once: a tracker that hangs in its close does not hold the recorder's
        waits = [_close_aside(c) for c in (tracker_close, recorder.close) if c is not None]
        for wait in waits:
            late = wait()
            if late is not None:
                e.add_note(f"closing after the failed set-up also failed: {late!r}")
        raise
    stopped_by = "limit"
    error: BaseException | None = None
    try:
        capture.motion.start()
        log.event("start", f"dish {dish.name} on {robot.name} ({robot.kind})")
        lights.begin()
        if watchdog is not None:
            watchdog.start()
        stopped_by = capture.run(frames, seconds, stop, progress, until_coverage)
        if stopped_by == "interrupt" and stop_reason is not None:
            stopped_by = f"interrupt: {stop_reason()}"
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    except BaseException as e:
        stopped_by = f"error: {type(e).__name__}: {e}"
        error = e
    finally:
        _stop_light_control(lights)  # its thread must not switch a light back on
        if watchdog is not None:
            watchdog.close()
        outage.give_up()
        # the tracker's process ends while the rig stops and the recorder finishes
        tracker_closed = _close_aside(tracking.close if tracking is not None else _nothing)
        try:
            problems = rig.safe_stop()
            _end_session(log, lights, stopped_by, problems)
            recorder.close()
        except BaseException as e:  # the recorder's error (a damaged session) stays first
            if error is not None:
                e.add_note(f"the sweep had stopped on: {error!r}")
            late = tracker_closed()
            if late is not None:
                e.add_note(f"the tracker's close also failed: {late!r}")
            raise
        late = tracker_closed()
        if late is not None:
            if error is None:
                error = late  # raised as SweepFailed below, with the whole sweep's result
            else:
                error.add_note(f"the tracker's close also failed: {late!r}")
    if progress is not None:
        progress(capture.progress)
    result = SweepResult(
        str(out),
        capture.progress,
        stopped_by,
        problems,
        recorder.bytes_images,
        lights.warnings,
        motion.estimate.count.figures(),
    )
    if error is not None:
        raise SweepFailed(result, error) from error
    return result


def _tracking(
    cfg: RigConfig,
    dish: Dish,
    robot: RobotConfig,
    rig: Rig,
    motion: MotionProgram,
    sink: Sink,
    sim: bool,
    started: StartedTracker,
) -> Tracking:
    """The dish tracker and the fused pose beside the loop (rig.sweep.tracking); its
    filter rebases with the sweep's odometry when the robot reconnects."""
    tracking = Tracking(
        cfg,
        dish,
        robot,
        rig.robot.axle_mm,
        robot.has_tilt and rig.tilt is not None,
        motion.odometry.pose,
        sink,
        deterministic=sim,
        started=started,
    )
    motion.odometry.on_rebase.append(tracking.filter.rebase)
    return tracking


def _health(
    cfg: RigConfig, robot: RobotConfig, rig: Rig, capture: Capture, sim: bool
) -> tuple[OutageControl, CameraWatchdog | None]:
    """The health step's gate on every frame, and the camera watchdog."""
    outage = OutageControl(
        rig,
        capture.motion,
        capture.log,
        HealthCheck(Limits.from_config(cfg)),
        None if sim else Reopener(rig, cfg, robot),
        cfg.sweep.reconnect_s,
        cfg.health.reconnect_after_s,
    )
    capture.admit = outage.admit
    # real time only: a simulated camera cannot stall, and its clock is virtual
    return outage, None if sim else CameraWatchdog(outage)


def _nothing() -> None:
    pass


def _close_aside(close: Callable[[], None]) -> Callable[[], BaseException | None]:
    """close() begun on a thread of its own; the function returned waits for it and
    returns what it raised (None if nothing). Never raises itself: it runs on the
    way to the safe stop."""
    failed: list[BaseException] = []

    def run() -> None:
        try:
            close()
        except BaseException as e:
            failed.append(e)

    thread = threading.Thread(target=run, name="rig-close", daemon=True)
    try:
        thread.start()
    except RuntimeError:  # no thread to be had: closed in place when waited for

        def in_place() -> BaseException | None:
            run()
            return failed[0] if failed else None

        return in_place

    def join() -> BaseException | None:
        thread.join()
        return failed[0] if failed else None

    return join


def _stop_light_control(lights: LightControl) -> None:
    with contextlib.suppress(Exception):  # the safe stop must run whatever happens here
        lights.close()


def _end_session(
    log: SessionLog, lights: LightControl, stopped_by: str, problems: list[str]
) -> None:
    """The last records: lights off, why the sweep stopped, what the safe stop
    could not do. Best effort: a failing recorder must not hide the first error."""
    try:
        log.light(log.clock.now(), Light.OFF, lights.switches.latency_s)
        for w in lights.warnings:
            log.event("light_timing", w)
        log.event("stop", stopped_by)
        for p in problems:
            log.event("safe_stop_failed", p)
    except Exception:
        pass
