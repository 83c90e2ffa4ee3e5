"""The tracking step of the capture loop: the camera as a position sensor.

Per frame: advance the pose filter with the wheel odometry, apply the newest
tracker result (of an earlier white frame) as a camera fix, record both, and hand
this frame to the tracker if it is white. The fused pose is what the motion
programs steer by (rig.track.fusion explains the filter, rig.track.runner how the
tracker runs beside the loop and why simulated sessions stay deterministic)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.config import Dish, RigConfig, RobotConfig
from rig.devices import Frame
from rig.robots.kinematics import Pose
from rig.robots.select import dish_base_z_mm
from rig.session import channels as ch
from rig.sweep.record import Sink
from rig.sweep.steps import Snapshot
from rig.track.dish import DishTracker
from rig.track.fusion import FusedPose, PoseFilter
from rig.track.process import ProcessRunner
from rig.track.runner import InlineRunner, Runner, ThreadRunner, TrackJob, TrackResult
from rig.track.sides import REACH_WORK_PX, Box, Rails, extent_ratio, locate, trusted_sides
from rig.track.silhouette import Camera, Silhouette

# × the fix's 1σ on an axis with one trusted side: a side's own error, not the mean of
# two (measured 2-3× the two-sided error, but the 1 mm 1σ is 4-7× that already); 2 made
# the filter lag a turn along a rail by 2.6 mm (sauce dish, bench_fusion), √2 did not
ONE_SIDE_SD = 1.41
# ... and with none (a dinner plate's image spans from one rail to the other): the box
# centre, between two sides each within reach of a rail. Measured off by up to 2.3 px
# (rice bowl, one side near a rail), mostly far less; left out instead, that axis ran
# on odometry for seconds (the dinner plate: 7.5 mm off after 2.5 s)
NO_SIDE_SD = 4.0


@dataclass(frozen=True)
class StartedTracker:
    """The dish tracker's runner, started before the rest of the sweep is set up (its
    process boots meanwhile), and the tracker's work radius."""

    runner: Runner
    work_radius: float


def start_tracker(deterministic: bool) -> StartedTracker:
    tracker = DishTracker()
    return StartedTracker(_runner(tracker, deterministic), tracker.cfg.work_radius)


class Tracking:
    def __init__(
        self,
        cfg: RigConfig,
        dish: Dish,
        robot: RobotConfig,
        axle_mm: float,
        tilt_platform: bool,
        start: Pose,
        sink: Sink,
        *,
        deterministic: bool,
        started: StartedTracker | None = None,
    ) -> None:
        i = cfg.camera.intrinsics()
        self.cam = Camera(i.fx, i.fy, i.cx, i.cy)
        self.height_at_zero_mm = cfg.guide.height_at_zero_mm
        self.silhouette = Silhouette(dish, dish_base_z_mm(dish, robot.kind, tilt_platform))
        self.filter = PoseFilter(start, axle_mm)
        a = cfg.arena
        self.rails = Rails(a.width_mm, a.depth_mm, a.guard_mm)
        self.image_size = (cfg.camera.width, cfg.camera.height)
        self.extent_scale = 1.0  # the tracker's box extents over the model's (rig.track.sides)
        self._predicted: dict[int, Box] = {}  # by frame seq: the box the pose predicted
        started = started or start_tracker(deterministic)
        self.work_radius = started.work_radius
        self.runner = started.runner
        self.sink = sink
        self.last = self.filter.estimate()

    def step(self, frame: Frame, light: str, snap: Snapshot) -> FusedPose:
        rs = snap.robot
        self.filter.predict(rs.t, rs.left_mm, rs.right_mm)
        result = self.runner.take()
        if result is not None:
            self._fix(rs.t, result)
        est = self.filter.estimate()
        self.last = est
        p = est.pose
        self.sink.message(
            ch.FUSED,
            rs.t,
            {
                "t": rs.t,
                "x_mm": p.x_mm,
                "y_mm": p.y_mm,
                "heading_deg": p.heading_deg,
                "sd_x_mm": est.sd_x_mm,
                "sd_y_mm": est.sd_y_mm,
                "sd_heading_deg": est.sd_heading_deg,
                "fixes": est.fixes,
                "rejected": est.rejected,
                "reanchored": est.reanchored,
            },
        )
        if light == "white":
            self.runner.submit(self._job(frame, snap, p))
        return est

    def close(self) -> None:
        self.runner.close()

    def _job(self, frame: Frame, snap: Snapshot, pose: Pose) -> TrackJob:
        cam_h = self.height_at_zero_mm + snap.guide.z_mm
        tilt, direction = _tilt_of(snap)
        world_dir = (direction + pose.heading_deg) % 360  # the platform turns with the robot
        box = self.silhouette.box_px(pose.x_mm, pose.y_mm, cam_h, self.cam, tilt, world_dir)
        self._predicted = {s: b for s, b in self._predicted.items() if s > frame.seq - 8}
        self._predicted[frame.seq] = box
        return TrackJob(
            frame.seq,
            frame.t + (frame.exposure_s + frame.readout_s) / 2,
            frame.image,
            self.silhouette.rim_radius_px(cam_h, self.cam),
            ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2),
            cam_h,
            tilt,
            direction,
            principal_px=(self.cam.cx, self.cam.cy),
        )

    def _fix(self, t: float, r: TrackResult) -> None:
        fix = r.fix
        fix_mm: list[float] | None = None
        sides: list[bool] | None = None
        used = False
        if fix.found:
            heading = math.degrees(self.filter.pose.heading_rad)
            used, fix_mm, sides = self._use(r, (r.tilt_direction_deg + heading) % 360)
        self.sink.message(
            ch.TRACK,
            t,
            {
                "t": t,
                "seq": r.seq,
                "frame_t": r.t_mid,
                "found": fix.found,
                "centre_px": list(fix.centre_px) if fix.found else None,
                "radius_px": fix.radius_px if fix.found else None,
                "box_px": list(fix.box_px) if fix.found else None,
                "confidence": fix.confidence,
                "edges": fix.edges,
                "fix_mm": fix_mm,
                "sides": sides,
                "used": used,
            },
        )

    def _use(self, r: TrackResult, direction: float) -> tuple[bool, list[float], list[bool]]:
        """The fix from the sides of the box that can be trusted (rig.track.sides),
        given to the filter: whether it used it, the fix, the sides."""
        fix, cam_h, sil, cam = r.fix, r.camera_height_mm, self.silhouette, self.cam
        x, y = sil.locate(fix.centre_px, cam_h, cam, r.tilt_deg, direction)
        boxes = [fix.box_px]
        if r.seq in self._predicted:
            boxes.append(self._predicted[r.seq])
        work_px = max(1, round(sil.rim_radius_px(cam_h, cam) / self.work_radius))
        sides = trusted_sides(
            boxes, self.rails, cam_h, cam, self.image_size, REACH_WORK_PX * work_px
        )
        ratio = extent_ratio(sil, fix.box_px, sides, (x, y), cam_h, cam, r.tilt_deg, direction)
        # learned only from a fix the filter accepts: a gated-out box (clutter, a
        # neighbour) would teach the scale its own wrong size
        extent = (
            self.extent_scale
            if ratio is None
            else self.extent_scale + 0.1 * (ratio - self.extent_scale)
        )
        fx, fy = locate(sil, fix.box_px, sides, cam_h, cam, r.tilt_deg, direction, extent, (x, y))
        scale = (_sd_scale(sides[0], sides[2]), _sd_scale(sides[1], sides[3]))
        fx, fy = (x if fx is None else fx), (y if fy is None else fy)
        used = self.filter.update(r.t_mid, fx, fy, fix.confidence, scale)
        if used:
            self.extent_scale = extent
        return used, [fx, fy], list(sides)


def _sd_scale(low: bool, high: bool) -> float:
    """The fix's uncertainty on an axis, × its 1σ, by which of its two sides are trusted."""
    if low and high:
        return 1.0
    return ONE_SIDE_SD if low or high else NO_SIDE_SD


def counts_coverage(est: FusedPose) -> bool:
    """Whether a frame at this fused pose counts into the coverage estimate: not
    before the camera's first fix, while the pose is only where the robot was assumed
    to be put down (a robot left elsewhere is re-anchored after a few fixes; its
    frames until then would count where it was not). `rig inspect` leaves out the
    same frames by `/robot/fused` `fixes` (docs/coverage.md)."""
    return est.fixes > 0


def _runner(tracker: DishTracker, deterministic: bool) -> Runner:
    """Real time: a thread, latest frame wins. Simulation: frame n's fix at frame n + 1
    exactly, so the session is deterministic, tracked in a process of its own (where
    the platform allows) while the capture thread renders the next frame."""
    if not deterministic:
        return ThreadRunner(tracker)
    return ProcessRunner(tracker) if ProcessRunner.available() else InlineRunner(tracker)


def _tilt_of(snap: Snapshot) -> tuple[float, float]:
    """The platform's tilt and direction (on the robot): measured when it is, else commanded."""
    ts = snap.tilt
    if ts is None:
        return 0.0, 0.0
    tilt = ts.measured_tilt_deg if ts.measured_tilt_deg is not None else ts.commanded_tilt_deg
    d = ts.measured_direction_deg
    return tilt, d if d is not None else ts.commanded_direction_deg
