"""The twin world: one shared state of robot, dish, tilt, guide and lights on a
virtual clock. Sim devices command it; the sim camera renders it."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from rig.clock import SimClock
from rig.config import Dish, RigConfig, RobotConfig
from rig.devices import Light
from rig.robots.coverage import reachable, sweep_area
from rig.robots.kinematics import (
    AXLE_MM,
    BODY_RADIUS_MM,
    Pose,
    integrate,
)
from rig.robots.select import dish_base_z_mm
from rig.sim.geometry import DishPose, Pinhole
from rig.sim.render import SceneRenderer
from rig.sim.slip import WheelSlip

STEP_S = 0.005


@dataclass
class LightEvent:
    t_effective: float
    light: Light


class TwinWorld:
    def __init__(
        self,
        cfg: RigConfig,
        dish: Dish,
        robot: RobotConfig,
        clock: SimClock,
        *,
        seed: int | None = None,
        use_tilt: bool = True,
    ) -> None:
        self.cfg = cfg
        self.dish = dish
        self.robot_cfg = robot
        self.clock = clock
        self.seed = cfg.sim.seed if seed is None else seed
        self.rng = np.random.default_rng(self.seed)
        intr = cfg.camera.intrinsics()
        self.cam = Pinhole(cfg.camera.width, cfg.camera.height, intr.fx, intr.fy, intr.cx, intr.cy)
        self.t = clock.now()
        # robot: starts in a corner of where it may go, heading along +x
        self.axle_mm = robot.axle_mm or AXLE_MM[robot.kind]
        self.area = reachable(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        # placed by hand where the coverage path starts (the sweep's odometry assumes it)
        start = sweep_area(
            cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
        )
        self.pose = Pose(start.x0, start.y0, 0.0)
        self.wheel_cmd = (0.0, 0.0)
        self.odo = [0.0, 0.0]  # commanded travel per wheel, as a real robot's step counters report
        slip = cfg.sim.robot_slip
        self.slip = (
            tuple(1.0 + self.rng.uniform(-slip, slip) for _ in range(2)) if slip else (1.0, 1.0)
        )
        self.dish_yaw_offset = float(self.rng.uniform(0, 2 * math.pi))
        # random slip on its own stream: off (None), sessions are what they were without it
        self.wheel_slip = (
            WheelSlip(cfg.sim.wheel_slip, self.seed) if cfg.sim.wheel_slip > 0 else None
        )
        self.dish_z = dish_base_z_mm(dish, robot.kind, robot.has_tilt and use_tilt)
        # guide
        self.guide_z = cfg.guide.sweep_min_mm
        self.guide_target = self.guide_z
        self.guide_speed = cfg.guide.speed_mm_s
        self.guide_status = "Idle"
        # tilt, as a vector tau * d(phi) so slewing is continuous through any direction
        self.has_tilt = robot.has_tilt and use_tilt and cfg.tilt is not None
        self.tilt_vec = np.zeros(2)
        self.tilt_target = np.zeros(2)
        self.tilt_rate = cfg.tilt.rate_dps if cfg.tilt else 30.0
        # lights
        self.light_events: list[LightEvent] = [LightEvent(-1e9, Light.OFF)]
        self.requested_light = Light.OFF
        # the LEDs' own random stream, so switching more or less often shifts no other stream
        self.light_rng = np.random.default_rng((self.seed, 11))
        sim, li = cfg.sim, cfg.lights
        self.led_latency_s = (
            li.latency_ms if sim.led_latency_ms is None else sim.led_latency_ms
        ) / 1e3
        self.led_jitter_s = (li.jitter_ms if sim.led_jitter_ms is None else sim.led_jitter_ms) / 1e3
        # ink hiding blocks (sim instrument for "hidden ink yields no marker")
        self.hide_block_s = 2.0
        self.renderer = SceneRenderer(
            self.cam,
            cfg.arena,
            cfg.sim,
            dish,
            cfg.guide.height_at_zero_mm + cfg.guide.sweep_max_mm,
            self.seed,
        )

    # --- time -------------------------------------------------------------------------------

    def advance(self, t: float) -> None:
        while self.t < t - 1e-12:
            dt = min(STEP_S, t - self.t)
            self._step(dt)
            self.t += dt

    def _step(self, dt: float) -> None:
        vl, vr = self.wheel_cmd
        self.odo[0] += vl * dt
        self.odo[1] += vr * dt
        sl, sr = self.slip
        if self.wheel_slip is not None:
            fl, fr = self.wheel_slip.factors(self.t)
            sl, sr = sl * fl, sr * fr
        p = integrate(self.pose, vl * dt * sl, vr * dt * sr, self.axle_mm)
        # guard rails: the body stops against them
        a = self.area
        self.pose = Pose(min(max(p.x_mm, a.x0), a.x1), min(max(p.y_mm, a.y0), a.y1), p.heading_rad)
        dz = self.guide_target - self.guide_z
        step = self.guide_speed * dt
        if abs(dz) <= step:
            self.guide_z = self.guide_target
            self.guide_status = "Idle"
        else:
            self.guide_z += math.copysign(step, dz)
            self.guide_status = "Run"
        d = self.tilt_target - self.tilt_vec
        n = float(np.hypot(*d))
        step = self.tilt_rate * dt
        self.tilt_vec = self.tilt_target.copy() if n <= step else self.tilt_vec + d * (step / n)

    # --- observations -----------------------------------------------------------------------

    @property
    def camera_height_mm(self) -> float:
        return self.cfg.guide.height_at_zero_mm + self.guide_z

    @property
    def tilt(self) -> tuple[float, float]:
        tau = float(np.hypot(*self.tilt_vec))
        phi = (
            math.degrees(math.atan2(-self.tilt_vec[1], self.tilt_vec[0])) % 360
            if tau > 1e-9
            else 0.0
        )
        return tau, phi

    def dish_pose(self) -> DishPose:
        tau, phi = self.tilt
        return DishPose(
            self.pose.x_mm,
            self.pose.y_mm,
            self.dish_z,
            self.pose.heading_rad + self.dish_yaw_offset,
            tau,
            (phi + math.degrees(self.pose.heading_rad)) % 360,  # the platform turns with the robot
        )

    def ink_hidden(self, t: float) -> bool:
        f = self.cfg.sim.hide_ink_fraction
        if f <= 0:
            return False
        block = int(math.floor(t / self.hide_block_s))
        return bool(np.random.default_rng((self.seed, 7, block)).random() < f)

    def set_light(self, light: Light, t: float) -> None:
        """A switch requested at `t` takes effect after the LEDs' true latency, with
        Gaussian jitter and an optional exponential tail ([sim] light_jitter_ms)."""
        rng = self.light_rng
        jitter = float(rng.normal(0.0, self.led_jitter_s)) if self.led_jitter_s > 0 else 0.0
        tail_mean = self.cfg.sim.light_jitter_ms / 1e3
        if tail_mean > 0:
            jitter += float(rng.exponential(tail_mean))
        t_eff = max(t, t + self.led_latency_s + jitter)
        # a later request cannot take effect before an earlier one
        t_eff = max(t_eff, self.light_events[-1].t_effective)
        self.light_events.append(LightEvent(t_eff, light))
        self.requested_light = light

    def row_weights(
        self, t0: float, exposure_s: float, readout_s: float, rows: int
    ) -> dict[Light, np.ndarray]:
        start = t0 + np.arange(rows) * (readout_s / rows)
        end = start + exposure_s
        out: dict[Light, np.ndarray] = {}
        ev = self.light_events
        # effective times never decrease: start at the last event before the exposure
        # (the skipped ones end before it), so a long sweep does not rescan its history
        first = max(0, bisect.bisect_right(ev, t0, key=lambda e: e.t_effective) - 1)
        for i in range(first, len(ev)):
            e = ev[i]
            s0 = e.t_effective
            s1 = ev[i + 1].t_effective if i + 1 < len(ev) else math.inf
            if s1 <= t0 or s0 >= t0 + readout_s + exposure_s:
                continue
            ov = np.clip(np.minimum(end, s1) - np.maximum(start, s0), 0, None) / exposure_s
            if np.any(ov > 0):
                out[e.light] = out.get(e.light, 0) + ov
        return out
