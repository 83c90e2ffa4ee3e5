"""The coordinator: the capture loop, the light schedule and the motion programs.

The camera sets the pace. Each iteration reads one frame, labels its light from
the logged switch times, snapshots every device state, hands all of it to the
recorder thread, updates the motion programs (latest-wins commands) and
switches the light for the next frame. Nothing in the loop waits on a robot.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rig import __version__
from rig.config import ConfigError, Dish, RigConfig, RobotConfig
from rig.devices import Frame, Light
from rig.lighting.schedule import SwitchLog, scheduled_light
from rig.rig import Rig
from rig.robots.coverage import WaypointFollower, coverage_path, sweep_area
from rig.robots.kinematics import BODY_RADIUS_MM, Odometry, Pose
from rig.robots.select import dish_top_mm
from rig.session import channels as ch
from rig.session.recorder import Recorder
from rig.session.writer import SessionWriter


@dataclass
class Progress:
    frames: int = 0
    pairs: int = 0
    coverage: float = 0.0
    by_light: dict[str, int] = field(default_factory=lambda: {k: 0 for k in ch.LIGHT_LABELS})
    t_elapsed: float = 0.0


@dataclass
class SweepResult:
    path: str
    progress: Progress
    stopped_by: str  # "limit" | "interrupt" | "error: ..."
    safe_stop_problems: list[str]
    images_bytes: int = 0


class CoverageGrid:
    def __init__(self, x0: float, y0: float, x1: float, y1: float, cell_mm: float) -> None:
        self.x0, self.y0, self.cell = x0, y0, cell_mm
        self.nx = max(1, math.ceil((x1 - x0) / cell_mm + 1e-9))
        self.ny = max(1, math.ceil((y1 - y0) / cell_mm + 1e-9))
        self.seen: set[tuple[int, int]] = set()

    def visit(self, x: float, y: float) -> None:
        i = min(self.nx - 1, max(0, int((x - self.x0) / self.cell)))
        j = min(self.ny - 1, max(0, int((y - self.y0) / self.cell)))
        self.seen.add((i, j))

    @property
    def fraction(self) -> float:
        return len(self.seen) / (self.nx * self.ny)


class MotionProgram:
    """Coverage path for the robot, a triangle wave for the camera height and a
    continuously varying tilt (any angle 0..max, any direction)."""

    def __init__(
        self, cfg: RigConfig, dish: Dish, robot: RobotConfig, rig: Rig, axle_mm: float
    ) -> None:
        self.cfg = cfg
        self.rig = rig
        area = sweep_area(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        lane = cfg.sweep.lane_mm or min(60.0, max(15.0, dish.diameter_mm / 3))
        self.follower = WaypointFollower(coverage_path(area, lane), robot.speed_mm_s, axle_mm)
        # the robot is placed by hand at the first waypoint, facing +x
        x, y = self.follower.path[0]
        self.odometry = Odometry(Pose(x, y, 0.0), axle_mm)
        self.grid = CoverageGrid(area.x0, area.y0, area.x1, area.y1, lane)
        g = cfg.guide
        self.z_lo, self.z_hi = g.sweep_min_mm, g.sweep_max_mm
        span = self.z_hi - self.z_lo
        self.z_speed = (
            min(g.speed_mm_s, 2 * span / cfg.sweep.z_period_s) if span > 0 else g.speed_mm_s
        )
        self.z_target = self.z_hi
        self.z_started = False
        self.tilt_next_t = 0.0
        self.t0: float | None = None

    def start(self) -> None:
        if self.z_hi > self.z_lo:
            self.rig.guide.move_to(self.z_lo)
            self.rig.guide.wait_idle(timeout_s=60.0)
        if self.rig.tilt is not None:
            self.rig.tilt.level()

    def update(self, t: float, pose: Pose, z_mm: float) -> None:
        if self.t0 is None:
            self.t0 = t
        el = t - self.t0
        left, right = self.follower.command(pose)
        self.rig.robot.set_wheel_speeds(left, right)
        self.grid.visit(pose.x_mm, pose.y_mm)
        if self.z_hi > self.z_lo and (not self.z_started or abs(z_mm - self.z_target) < 0.5):
            if self.z_started:
                self.z_target = self.z_lo if self.z_target == self.z_hi else self.z_hi
            self.z_started = True
            self.rig.guide.move_to(self.z_target, self.z_speed)
        tilt = self.rig.tilt
        if tilt is not None and el >= self.tilt_next_t:
            self.tilt_next_t = el + 0.2
            period = self.cfg.sweep.tilt_period_s
            amp = self.cfg.tilt.sweep_max_deg if self.cfg.tilt else 0.0
            tau = amp * abs(math.sin(math.pi * el / period))
            phi = (360.0 * el / (2.7 * period)) % 360.0
            tilt.set_tilt(min(tau, tilt.max_tilt_deg), phi)


ProgressFn = Callable[[Progress], None]

CAMERA_CLEARANCE_MM = 50.0  # closest the lens may come to the top of the dish


def check_geometry(cfg: RigConfig, dish: Dish, robot: RobotConfig, tilt: bool) -> None:
    """Refuse a sweep whose lowest camera position would hit (or nearly touch) the dish."""
    tilt_deg = cfg.tilt.sweep_max_deg if (tilt and cfg.tilt is not None) else 0.0
    top = dish_top_mm(dish, robot.kind, tilt, tilt_deg)
    lowest = cfg.guide.height_at_zero_mm + cfg.guide.sweep_min_mm
    if lowest - top < CAMERA_CLEARANCE_MM:
        raise ConfigError(
            cfg.path,
            "guide.height_at_zero_mm",
            f"the camera at its lowest ({cfg.guide.height_at_zero_mm:g} + sweep_min_mm "
            f"{cfg.guide.sweep_min_mm:g} = {lowest:g} mm above the platform) must be at least "
            f"{CAMERA_CLEARANCE_MM:g} mm above the top of {dish.name} on the {robot.kind} "
            f"({top:.0f} mm); raise height_at_zero_mm or sweep_min_mm",
        )


def timing_warnings(cfg: RigConfig, guard_ms: float = 2.0, delivery_ms: float = 1.0) -> list[str]:
    """What in the camera and light timing will cost every pair, said up front.

    The sweep requests a switch right after a frame is delivered; it takes effect
    latency_ms later. Unless that lands in the dark gap before an exposure (with the
    labeller's guard), each switch spoils the frame it falls in, and then no clean
    white frame is ever next to a clean UV frame: annotation finds no pairs."""
    c, li = cfg.camera, cfg.lights
    period_ms = 1000.0 / c.fps
    gap_ms = period_ms - c.exposure_ms - c.readout_ms
    phase_ms = (li.latency_ms + delivery_ms) % period_ms
    if phase_ms + guard_ms < gap_ms:
        return []
    return [
        f"{cfg.path}: [lights.latency_ms] a switch takes effect {li.latency_ms:g} ms after it "
        f"is requested, outside the {gap_ms:.1f} ms gap between one frame's readout and the "
        f"next exposure at {c.fps:g} fps: the frame after every switch will be mixed and no "
        "white frame will sit next to a UV frame (no pairs); shorten camera.exposure_ms, "
        "lower camera.fps, or measure the latency again"
    ]


def _session_metadata(
    cfg: RigConfig, dish: Dish, robot: RobotConfig, sim: bool, seed: int | None, tilt: bool
) -> dict[str, dict[str, object]]:
    intr = cfg.camera.intrinsics()
    return {
        ch.META_SESSION: {
            "software": "rig",
            "version": __version__,
            "format": ch.FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "sim": "true" if sim else "false",
            "seed": seed if seed is not None else "",
            "robot": robot.name,
            "robot_kind": robot.kind,
            "tilt": "true" if tilt else "false",
            "dish": dish.name,
            "background": cfg.sim.background if sim else "",
        },
        ch.META_CAMERA: {
            "width": cfg.camera.width,
            "height": cfg.camera.height,
            "fps": cfg.camera.fps,
            "fx": intr.fx,
            "fy": intr.fy,
            "cx": intr.cx,
            "cy": intr.cy,
            "height_at_zero_mm": cfg.guide.height_at_zero_mm,
            "exposure_s": cfg.camera.exposure_ms / 1e3,
            "readout_s": cfg.camera.readout_ms / 1e3,
            "light_latency_s": cfg.lights.latency_ms / 1e3,
            "lights_every_n_frames": cfg.lights.every_n_frames,
        },
        ch.META_DISH: {
            "name": dish.name,
            "class_id": dish.class_id,
            "shape": dish.shape,
            "diameter_mm": dish.diameter_mm,
            "height_mm": dish.height_mm,
            "weight_g": dish.weight_g,
            "box_mm": dish.box_mm,
            "ink_rgb": ",".join(str(c) for c in dish.ink_rgb),
            "keypoints": dish.keypoints,
            "top_diameter_mm": dish.top_diameter_mm,
            "pick_rim_diameter_mm": dish.pick_rim_diameter_mm,
        },
        ch.META_CATALOG: {"names": json.dumps({str(k): v for k, v in cfg.catalog.names().items()})},
        ch.META_CONFIG: {"path": cfg.path, "toml": cfg.raw_toml},
    }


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
) -> SweepResult:
    """Run one sweep and leave a valid session at `out`, whatever happens.
    Ctrl-C (KeyboardInterrupt) or `stop` ends it cleanly; other errors are
    recorded in the session, the rig is stopped safely, then the error is raised."""
    if frames is None and seconds is None:
        raise ValueError("give frames or seconds")
    writer = SessionWriter(out, flush_every_s=cfg.sweep.flush_every_s, profile="rig")
    for name, values in _session_metadata(
        cfg, dish, robot, sim, cfg.sim.seed if sim else None, rig.tilt is not None
    ).items():
        writer.metadata(name, values)
    recorder = Recorder(writer, cfg.camera.jpeg_quality)
    clock = rig.clock
    switches = SwitchLog(cfg.lights.latency_ms / 1e3)
    axle = rig.robot.axle_mm
    motion = MotionProgram(cfg, dish, robot, rig, axle)
    truth = getattr(rig.camera, "truth_message", None)
    prog = Progress()
    n_every = cfg.lights.every_n_frames
    stopped_by = "limit"
    error: BaseException | None = None
    prev_label: str | None = None
    t_start = clock.now()

    def event(kind: str, message: str) -> None:
        recorder.message(
            ch.EVENT, clock.now(), {"t": clock.now(), "kind": kind, "message": message}
        )

    try:
        motion.start()
        event("start", f"dish {dish.name} on {robot.name} ({robot.kind})")
        sw = rig.lights.set(scheduled_light(0, n_every))
        switches.add(sw.t, sw.light)
        recorder.message(
            ch.LIGHTS, sw.t, {"t": sw.t, "light": sw.light.value, "latency_s": switches.latency_s}
        )
        current = sw.light
        i = 0
        t_start = clock.now()
        while True:
            if frames is not None and i >= frames:
                break
            if seconds is not None and clock.now() - t_start >= seconds:
                break
            if stop is not None and stop.is_set():
                stopped_by = "interrupt"
                break
            frame: Frame = rig.camera.read()
            fl = switches.label(frame.t, frame.exposure_s, frame.readout_s)
            rs = rig.robot.state()
            pose = motion.odometry.update(rs.left_mm, rs.right_mm)
            gs = rig.guide.state()
            recorder.message(
                ch.ROBOT,
                rs.t,
                {
                    "t": rs.t,
                    "robot": robot.name,
                    "kind": robot.kind,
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
            recorder.message(
                ch.GUIDE,
                gs.t,
                {
                    "t": gs.t,
                    "z_mm": gs.z_mm,
                    "camera_height_mm": cfg.guide.height_at_zero_mm + gs.z_mm,
                    "status": gs.status,
                },
            )
            if rig.tilt is not None:
                ts = rig.tilt.state()
                recorder.message(ch.TILT, ts.t, asdict(ts))
            recorder.message(
                ch.FRAME,
                frame.t,
                {
                    "seq": frame.seq,
                    "t": frame.t,
                    "exposure_s": frame.exposure_s,
                    "readout_s": frame.readout_s,
                    "width": frame.image.shape[1],
                    "height": frame.image.shape[0],
                    "light": fl.label,
                    "light_source": "switch_timestamps",
                    "light_reason": fl.reason,
                },
            )
            recorder.image(frame.seq, frame.t, frame.image)
            if truth is not None:
                recorder.message(ch.TRUTH, frame.t, truth(frame.seq))

            prog.frames += 1
            prog.by_light[fl.label] += 1
            if {prev_label, fl.label} == {"white", "uv"}:
                prog.pairs += 1
                prev_label = None  # a frame belongs to one pair at most
            else:
                prev_label = fl.label
            motion.update(clock.now(), pose, gs.z_mm)
            prog.coverage = motion.grid.fraction
            prog.t_elapsed = clock.now() - t_start

            i += 1
            nxt = scheduled_light(i, n_every)
            if nxt != current:
                sw = rig.lights.set(nxt)
                switches.add(sw.t, sw.light)
                recorder.message(
                    ch.LIGHTS,
                    sw.t,
                    {"t": sw.t, "light": sw.light.value, "latency_s": switches.latency_s},
                )
                current = nxt
            if progress is not None:
                progress(prog)
    except KeyboardInterrupt:
        stopped_by = "interrupt"
    except BaseException as e:
        stopped_by = f"error: {type(e).__name__}: {e}"
        error = e
    finally:
        problems = rig.safe_stop()
        try:
            t = clock.now()
            recorder.message(
                ch.LIGHTS, t, {"t": t, "light": Light.OFF.value, "latency_s": switches.latency_s}
            )
            event("stop", stopped_by)
            for p in problems:
                event("safe_stop_failed", p)
        except Exception:
            pass
        recorder.close()
    if progress is not None:
        progress(prog)
    result = SweepResult(str(out), prog, stopped_by, problems, recorder.bytes_images)
    if error is not None:
        raise error
    return result
