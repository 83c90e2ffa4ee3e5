"""The emulated camera's sensor, beside the twin world in `rig emulate`.

One `Sensor` per connected camera (rig.twin.camera is the driver side): frame
`seq` starts its exposure at `t = start + seq / fps` on CLOCK_MONOTONIC. For
each, the sensor waits until the middle of the exposure, takes the world's
state at that moment, waits until the readout has ended (so every light change
that reaches this frame is known), lights the rows by the emulated LEDs (the
hub's port power as the driver side reports it, plus the `[sim]` LED latency
and jitter, through the rolling shutter) and renders with rig.sim's renderer,
the simulator's own scene for the same config and seed. Rendering runs here,
not in the sweep's process, as a camera's sensor is not the PC's CPU either.
A frame time the renderer cannot keep up with is lost (a gap in `seq`,
counted in `missed`). Each rendered frame's truth goes to the truth file, if
any (docs/emulate.md, "Twin truth").
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from rig.clock import SystemClock
from rig.devices import Light
from rig.lighting.emulated_leds import EmulatedLeds
from rig.sim.geometry import DishPose, Pinhole
from rig.sim.render import SceneRenderer, Truth
from rig.twin.world import LiveWorld, WorldState

TRANSFER_S = 0.001  # readout end → the frame leaves the sensor
LIGHT_NAMES = {Light.WHITE: "white", Light.UV: "uv", Light.OFF: "dark"}


@dataclass(frozen=True)
class SensorSpec:
    """The camera as its driver is configured (the sweep's config, which may differ
    from the one `rig emulate` was started with)."""

    width: int
    height: int
    fps: float
    fx: float
    fy: float
    cx: float
    cy: float
    exposure_s: float
    readout_s: float

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SensorSpec:
        spec = SensorSpec(**{k: d[k] for k in SensorSpec.__dataclass_fields__})
        if not (0 < spec.width <= 8192 and 0 < spec.height <= 8192 and 0 < spec.fps <= 1000):
            raise ValueError(f"camera {spec.width}x{spec.height} at {spec.fps} fps is out of range")
        return spec


class Sensor:
    def __init__(
        self,
        world: LiveWorld,
        spec: SensorSpec,
        send: Callable[[dict[str, Any], bytes], None],
        truth: IO[str] | None = None,
        truth_lock: threading.Lock | None = None,
        camera_id: int = 0,
    ) -> None:
        cfg = world.cfg
        self.world = world
        self.spec = spec
        self._send = send
        self._truth = truth
        self._truth_lock = truth_lock or threading.Lock()
        self.camera_id = camera_id
        s, li = cfg.sim, cfg.lights
        latency = li.latency_ms if s.led_latency_ms is None else s.led_latency_ms
        jitter = li.jitter_ms if s.led_jitter_ms is None else s.led_jitter_ms
        self.clock = SystemClock()
        self.leds = EmulatedLeds(self.clock, 1, 2, latency / 1e3, jitter / 1e3, seed=camera_id)
        # the room's light until the driver says it watches the hub's LEDs
        self.leds.events = [(-math.inf, Light.WHITE)]
        self._watched = False
        self.cam = Pinhole(spec.width, spec.height, spec.fx, spec.fy, spec.cx, spec.cy)
        g = cfg.guide
        self.renderer = SceneRenderer(
            self.cam,
            cfg.arena,
            cfg.sim,
            world.dish,
            g.height_at_zero_mm + g.sweep_max_mm,
            cfg.sim.seed,
        )
        self._warm_up(g.height_at_zero_mm)
        self.true_readout_s = spec.readout_s if s.readout_ms is None else s.readout_ms / 1e3
        self.motion_blur = s.motion_blur
        self.start_t = math.inf
        self.missed = 0
        self._woke_late = 0.0
        self.rendered = 0
        self.render_s = 0.0  # wall time spent rendering
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="twin-sensor", daemon=True)

    def _warm_up(self, cam_h: float) -> None:
        """The renderer builds its per-light caches on first use (hundreds of ms):
        done now, so the first frames of the stream are on time."""
        proj = self.renderer.project(DishPose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), cam_h)
        for light in (Light.WHITE, Light.UV, Light.OFF):
            self.renderer.render(proj, {light: np.ones(self.spec.height)}, 0.0, 0)

    def start(self) -> Sensor:
        if self._thread.ident is None:  # once: a second `stream` changes nothing
            self.start_t = self.clock.now() + 1.0 / self.spec.fps
            self._thread.start()
        return self

    def light(self, t_power: float, light: Light) -> None:
        """The hub's ports changed power at `t_power` (the driver side saw it)."""
        if not self._watched:
            self._watched = True
            self.leds.events = [(-math.inf, Light.OFF)]  # from now on, only the LEDs light it
        self.leds.switch(t_power, light)

    def _run(self) -> None:
        clock, spec, seq = self.clock, self.spec, 0
        span = spec.exposure_s + self.true_readout_s
        try:
            while not self._stop.is_set():
                t0 = self.start_t + seq / spec.fps
                t_mid = t0 + span / 2
                if self._stop.wait(max(0.0, t_mid - clock.now())):
                    return
                late = clock.now() - t_mid
                if late > 1.0 / spec.fps:  # fell behind by a frame or more: those are lost
                    skip = math.floor(late * spec.fps)
                    self.missed += skip
                    seq += skip
                    continue
                # woken a little late (a loaded machine), other emulators' reports may
                # have carried the world past t_mid: it answers from its kept past, so
                # the frame shows the dish where it was at its stamp (rig.twin.world)
                state = self.world.state(t_mid)
                self._woke_late = late
                if self._stop.wait(max(0.0, t0 + span + TRANSFER_S - clock.now())):
                    return
                c0 = time.perf_counter()
                image, header = self._render(seq, t0, state)
                self.render_s += time.perf_counter() - c0
                self._send(header, image.tobytes())
                seq += 1
        except OSError:
            return  # the driver went away

    def _render(self, seq: int, t0: float, s: WorldState) -> tuple[np.ndarray, dict[str, Any]]:
        spec = self.spec
        weights = self.leds.row_weights(t0, spec.exposure_s, self.true_readout_s, spec.height)
        pose = DishPose(
            s.x_mm, s.y_mm, s.dish_z_mm, math.radians(s.dish_yaw_deg), s.tilt_deg,
            s.tilt_direction_deg,
        )  # fmt: skip
        cam_h = s.camera_height_mm
        proj = self.renderer.project(pose, cam_h)
        image, occl = self.renderer.render(
            proj, weights, t0, seq, s.ink_hidden, self._blur(s, cam_h)
        )
        self.rendered += 1
        if self._truth is not None:
            truth = self.renderer.truth(proj, s.ink_hidden, occl)
            self._write_truth(seq, t0, weights, truth, s)
        h, w = image.shape[:2]
        return image, {"seq": seq, "t": t0, "width": w, "height": h}

    def _blur(self, s: WorldState, cam_h: float) -> tuple[float, float]:
        """An open shutter for the whole frame period, as rig.sim's camera smears."""
        if not self.motion_blur:
            return (0.0, 0.0)
        v = 0.5 * (s.left_mm_s + s.right_mm_s)
        scale = self.cam.fx / (cam_h - s.dish_z_mm) / self.spec.fps
        h = math.radians(s.heading_deg)
        return (v * math.cos(h) * scale, -v * math.sin(h) * scale)

    def _write_truth(
        self, seq: int, t0: float, weights: dict[Light, np.ndarray], truth: Truth, s: WorldState
    ) -> None:
        assert self._truth is not None
        full = [lt for lt, w in weights.items() if np.all(w >= 1 - 1e-9)]
        box = truth.box_px
        line = {
            "camera": self.camera_id,
            "seq": seq,
            "t": t0,
            "light": LIGHT_NAMES[full[0]] if full else "mixed",
            "box_px": list(box) if box else None,
            "centre_px": [(box[0] + box[2]) / 2, (box[1] + box[3]) / 2] if box else None,
            "grasp_px": list(truth.grasp_px) if truth.grasp_px else None,
            "keypoints_px": [[x, y, v] for x, y, v in truth.keypoints_px],
            "dish_xy_mm": [s.x_mm, s.y_mm],
            "heading_deg": s.heading_deg,
            "dish_yaw_deg": s.dish_yaw_deg % 360,
            "tilt_deg": s.tilt_deg,
            "tilt_direction_deg": s.tilt_direction_deg,
            "camera_height_mm": s.camera_height_mm,
            "mm_per_px": s.camera_height_mm / self.cam.fx,
            "wheels_mm_s": [s.left_mm_s, s.right_mm_s],
            "sampled_late_s": s.t - (t0 + (self.spec.exposure_s + self.true_readout_s) / 2),
            "woke_late_s": self._woke_late,
        }
        with self._truth_lock:
            self._truth.write(json.dumps(line) + "\n")
            self._truth.flush()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2)
        self.renderer.close()
