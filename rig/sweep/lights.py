"""How the sweep switches the lights with the frames.

A `LightControl` decides when to request each switch and keeps the `SwitchLog`
the labeller reads. The capture loop tells it when a frame has been read and
never waits on it beyond that call."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from rig.devices import Frame, Light, Lights, LightSwitch
from rig.lighting.schedule import SwitchLog, scheduled_light

OnSwitch = Callable[[LightSwitch], None]


class LightControl(Protocol):
    switches: SwitchLog

    def begin(self) -> None:
        """Switch to the first frame's light before the first frame is read."""
        ...

    def after_frame(self, index: int, frame: Frame) -> None:
        """Frame number `index` (0-based, in this sweep) has been read."""
        ...

    def close(self) -> None: ...


class FrameLockedLights:
    """The switch for frame i+1 is requested as soon as frame i has been read:
    it lands in time only when the request-to-LED latency fits the gap between
    one frame's readout and the next exposure (see checks.timing_warnings)."""

    def __init__(
        self, lights: Lights, every_n_frames: int, latency_s: float, on_switch: OnSwitch
    ) -> None:
        self.lights = lights
        self.every_n = every_n_frames
        self.switches = SwitchLog(latency_s)
        self.on_switch = on_switch
        self.current: Light | None = None

    def _set(self, light: Light) -> None:
        sw = self.lights.set(light)
        self.switches.add(sw.t, sw.light)
        self.on_switch(sw)
        self.current = light

    def begin(self) -> None:
        self._set(scheduled_light(0, self.every_n))

    def after_frame(self, index: int, frame: Frame) -> None:
        nxt = scheduled_light(index + 1, self.every_n)
        if nxt != self.current:
            self._set(nxt)

    def close(self) -> None:
        pass
