"""Sim devices: each implements its rig.devices protocol on the shared TwinWorld."""

from __future__ import annotations

import math

import cv2
import numpy as np

from rig.clock import SimClock
from rig.devices import (
    Frame,
    GuideState,
    Intrinsics,
    Light,
    LightSwitch,
    LimitError,
    RobotState,
    TiltState,
)
from rig.robots.kinematics import MAX_SPEED_MM_S
from rig.sim.render import Truth
from rig.sim.world import TwinWorld


class SimRobot:
    def __init__(self, world: TwinWorld) -> None:
        self.world = world
        self.name = world.robot_cfg.name
        self.kind = world.robot_cfg.kind
        self.axle_mm = world.axle_mm
        self.max_speed_mm_s = MAX_SPEED_MM_S[self.kind]

    def set_wheel_speeds(self, left_mm_s: float, right_mm_s: float) -> None:
        lim = self.max_speed_mm_s
        if not (math.isfinite(left_mm_s) and math.isfinite(right_mm_s)):
            raise LimitError(f"{self.name}: wheel speeds must be finite")
        self.world.advance(self.world.clock.now())
        self.world.wheel_cmd = (max(-lim, min(lim, left_mm_s)), max(-lim, min(lim, right_mm_s)))

    def stop(self) -> None:
        self.world.advance(self.world.clock.now())
        self.world.wheel_cmd = (0.0, 0.0)

    def state(self) -> RobotState:
        w = self.world
        w.advance(w.clock.now())
        return RobotState(w.t, w.odo[0], w.odo[1], w.wheel_cmd[0], w.wheel_cmd[1], 7.9)

    def close(self) -> None:
        self.stop()


class SimGuide:
    def __init__(self, world: TwinWorld) -> None:
        self.world = world
        self.travel_mm = world.cfg.guide.travel_mm

    def move_to(self, z_mm: float, speed_mm_s: float | None = None) -> None:
        if not (math.isfinite(z_mm) and 0 <= z_mm <= self.travel_mm):
            raise LimitError(f"guide: z {z_mm} mm outside 0..{self.travel_mm} mm")
        w = self.world
        w.advance(w.clock.now())
        w.guide_target = z_mm
        w.guide_speed = min(speed_mm_s or w.cfg.guide.speed_mm_s, w.cfg.guide.speed_mm_s)

    def wait_idle(self, timeout_s: float) -> None:
        w = self.world
        remaining = abs(w.guide_target - w.guide_z) / max(w.guide_speed, 1e-6)
        assert isinstance(w.clock, SimClock)
        w.clock.sleep(min(remaining, timeout_s))
        w.advance(w.clock.now())

    def state(self) -> GuideState:
        w = self.world
        w.advance(w.clock.now())
        return GuideState(w.t, w.guide_z, w.guide_status)

    def hold(self) -> None:
        w = self.world
        w.advance(w.clock.now())
        w.guide_target = w.guide_z

    def close(self) -> None:
        self.hold()


class SimTilt:
    def __init__(self, world: TwinWorld) -> None:
        self.world = world
        self.max_tilt_deg = world.cfg.tilt.max_tilt_deg if world.cfg.tilt else 15.0
        self._cmd = (0.0, 0.0)

    def set_tilt(
        self, tilt_deg: float, direction_deg: float, rate_dps: float | None = None
    ) -> None:
        if not (math.isfinite(tilt_deg) and math.isfinite(direction_deg)):
            raise LimitError("tilt: angles must be finite")
        if not 0 <= tilt_deg <= self.max_tilt_deg:
            raise LimitError(f"tilt: {tilt_deg}° outside 0..{self.max_tilt_deg}°")
        w = self.world
        w.advance(w.clock.now())
        phi = math.radians(direction_deg)
        w.tilt_target = np.array([tilt_deg * math.cos(phi), -tilt_deg * math.sin(phi)])
        if rate_dps:
            w.tilt_rate = rate_dps
        self._cmd = (tilt_deg, direction_deg % 360)

    def level(self) -> None:
        self.set_tilt(0.0, 0.0)

    def state(self) -> TiltState:
        w = self.world
        w.advance(w.clock.now())
        tau, phi = w.tilt
        return TiltState(w.t, self._cmd[0], self._cmd[1], tau, phi)

    def close(self) -> None:
        self.level()


class SimLights:
    def __init__(self, world: TwinWorld) -> None:
        self.world = world

    def set(self, light: Light) -> LightSwitch:
        return self.set_at(light, self.world.clock.now())

    def set_at(self, light: Light, t: float) -> LightSwitch:
        """The request as a light thread would have sent it at virtual time `t`
        (the phase-locked scheduler's sim driver; `t` may lie ahead of the clock)."""
        self.world.set_light(light, t)
        return LightSwitch(t, light)

    def current(self) -> Light:
        return self.world.requested_light

    def close(self) -> None:
        self.set(Light.OFF)


class SimCamera:
    """Frames on a fixed period; reading one advances the virtual clock to the end of
    its readout, so the camera sets the pace exactly as a real one does."""

    def __init__(self, world: TwinWorld, transfer_s: float = 0.001) -> None:
        c = world.cfg.camera
        self.world = world
        self.width, self.height, self.fps = c.width, c.height, c.fps
        i = c.intrinsics()
        self.intrinsics = Intrinsics(i.fx, i.fy, i.cx, i.cy)
        self.exposure_s = c.exposure_ms / 1e3
        self.readout_s = c.readout_ms / 1e3  # what the camera reports, as a real driver does
        sim_readout = world.cfg.sim.readout_ms
        self.true_readout_s = self.readout_s if sim_readout is None else sim_readout / 1e3
        self.transfer_s = transfer_s
        self.seq = 0
        self.t_first = world.clock.now() + 1.0 / self.fps
        self.truths: dict[int, tuple[str, Truth, dict[str, float]]] = {}
        self.keep_truth = 4
        # the renderer shares its rows between two threads of its own (rig.sim.parallel);
        # OpenCV's pool on top of them only adds threads that wait (and spin) for one of
        # the two cores. Results do not depend on it; restored when the camera closes.
        self._cv_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)

    def read(self) -> Frame:
        w = self.world
        seq = self.seq
        self.seq += 1
        t0 = self.t_first + seq / self.fps
        span = self.true_readout_s + self.exposure_s
        clock = w.clock
        assert isinstance(clock, SimClock)
        w.advance(t0 + span / 2)
        pose = w.dish_pose()
        cam_h = w.camera_height_mm
        weights = w.row_weights(t0, self.exposure_s, self.true_readout_s, self.height)
        w.renderer.prepare(weights, cam_h)  # the platform is warped while the dish is projected
        proj = w.renderer.project(pose, cam_h)
        hidden = w.ink_hidden(t0)
        blur = (0.0, 0.0)
        if w.cfg.sim.motion_blur:
            # an open shutter for the whole frame period: what a slow exposure would smear
            vl, vr = w.wheel_cmd
            v = 0.5 * (vl + vr)
            scale = w.cam.fx / (cam_h - pose.z_mm)
            period = 1.0 / self.fps
            blur = (
                v * math.cos(w.pose.heading_rad) * scale * period,
                -v * math.sin(w.pose.heading_rad) * scale * period,
            )
        image, occl = w.renderer.render(proj, weights, t0, seq, hidden, blur)
        truth = w.renderer.truth(proj, hidden, occl)
        full = [lt for lt, ww in weights.items() if np.all(ww >= 1 - 1e-9)]
        label = (
            {Light.WHITE: "white", Light.UV: "uv", Light.OFF: "dark"}[full[0]] if full else "mixed"
        )
        tau, phi = pose.tilt_deg, pose.tilt_direction_deg
        extra = {
            "dish_x_mm": pose.x_mm,
            "dish_y_mm": pose.y_mm,
            "dish_yaw_deg": math.degrees(pose.yaw_rad) % 360,
            "tilt_deg": tau,
            "tilt_direction_deg": phi,
            "camera_height_mm": cam_h,
            "mm_per_px": cam_h / w.cam.fx,
        }
        self.truths[seq] = (label, truth, extra)
        self.truths.pop(seq - self.keep_truth, None)
        clock.advance_to(t0 + span + self.transfer_s)
        w.advance(clock.now())
        return Frame(seq, t0, self.exposure_s, self.readout_s, image)

    def truth_message(self, seq: int) -> dict[str, object]:
        label, t, extra = self.truths[seq]
        return {
            "seq": seq,
            "light": label,
            "grasp_px": list(t.grasp_px) if t.grasp_px else None,
            "keypoints_px": [[x, y, v] for x, y, v in t.keypoints_px],
            "box_px": list(t.box_px) if t.box_px else None,
            "dish_xy_mm": [extra["dish_x_mm"], extra["dish_y_mm"]],
            "dish_yaw_deg": extra["dish_yaw_deg"],
            "tilt_deg": extra["tilt_deg"],
            "tilt_direction_deg": extra["tilt_direction_deg"],
            "camera_height_mm": extra["camera_height_mm"],
            "mm_per_px": extra["mm_per_px"],
        }

    def close(self) -> None:
        self.world.renderer.close()
        cv2.setNumThreads(self._cv_threads)
