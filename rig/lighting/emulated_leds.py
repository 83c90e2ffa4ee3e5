"""LED strings on an emulated hub's ports, as an emulated camera sees them.

`rig emulate` runs the lights on the fake USB backend (rig.lighting.fakehub): the
real driver sends real hub class requests and the fake hub's port power follows.
`EmulatedLeds` watches that port power and turns it into light on the scene,
`latency` (plus Gaussian jitter) after each change, the way VBUS rise and the LED
driver delay a real one; the replay camera (rig.camera.replay, `uv=` option)
blends its white-lit and UV-lit images row by row by these lights through its
rolling shutter; the twin camera (rig.twin) tells its server of each change of
the ports' power, and the server's `EmulatedLeds` lights the twin world with it.
So `rig lights calibrate` and the phase-locked sweep can be run against the
emulators with a latency they were not told.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.clock import Clock
from rig.devices import Light


class EmulatedLeds:
    def __init__(
        self,
        clock: Clock,
        white_port: int,
        uv_port: int,
        latency_s: float,
        jitter_s: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.clock = clock
        self.white_port = white_port
        self.uv_port = uv_port
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self.events: list[tuple[float, Light]] = [(-math.inf, Light.OFF)]
        # told (t, light) of each change of the ports' power (before the latency)
        self.on_power: Callable[[float, Light], None] | None = None

    def attach(self, lights: Any) -> bool:
        """Watch the fake hub behind `lights` (an opened fakehub:// UsbHubLights);
        False when there is none (real hardware: nothing to emulate)."""
        backend = getattr(lights, "backend", None)
        hub = getattr(lights, "hub", None)
        if backend is None or hub is None or not hasattr(backend, "hub"):
            return False
        fake = backend.hub(hub.location)
        self.white_port, self.uv_port = lights.white_port, lights.uv_port
        fake.watchers.append(self._changed)
        self._changed(fake)
        return True

    def _changed(self, fake: Any) -> None:
        white, uv = fake.vbus(self.white_port), fake.vbus(self.uv_port)
        light = Light.UV if uv and not white else Light.WHITE if white and not uv else Light.OFF
        if white and uv:
            light = Light.WHITE  # both lit: white swamps the violet cast
        self.switch(self.clock.now(), light)

    def switch(self, t_power: float, light: Light) -> None:
        """The ports' power changed at `t_power` to give `light`: it is seen after
        the latency (and jitter). The twin camera's server is told of the changes by
        its client this way (rig.twin)."""
        jitter = float(self._rng.normal(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0
        t = t_power + max(0.0, self.latency_s + jitter)
        with self._lock:
            t = max(t, self.events[-1][0])
            if light != self.events[-1][1]:
                self.events.append((t, light))
        if self.on_power is not None:
            self.on_power(t_power, light)

    def row_weights(
        self, t0: float, exposure_s: float, readout_s: float, rows: int
    ) -> dict[Light, np.ndarray]:
        """Per light, the share of each row's exposure under it."""
        start = t0 + np.arange(rows) * (readout_s / rows)
        end = start + exposure_s
        with self._lock:
            ev = list(self.events)
        out: dict[Light, np.ndarray] = {}
        for i, (s0, light) in enumerate(ev):
            s1 = ev[i + 1][0] if i + 1 < len(ev) else math.inf
            ov = np.clip(np.minimum(end, s1) - np.maximum(start, s0), 0, None) / exposure_s
            if np.any(ov > 0):
                out[light] = out.get(light, 0) + ov
        return out
