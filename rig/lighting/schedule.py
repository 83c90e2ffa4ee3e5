"""Light schedule and the per-frame light label decided from switch timestamps.

Row r of a rolling-shutter frame starting at t exposes [t + r*readout/H, + exposure];
the frame as a whole spans [t, t + readout + exposure]. A switch that becomes
effective inside that span (widened by a guard for latency uncertainty) lights
some rows one way and others the other way: the frame is mixed.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

from rig.devices import Light


def scheduled_light(seq: int, every_n_frames: int) -> Light:
    """White for the first N frames, then UV for N, and so on."""
    return Light.WHITE if (seq // every_n_frames) % 2 == 0 else Light.UV


LABEL_OF = {Light.WHITE: "white", Light.UV: "uv", Light.OFF: "dark"}


@dataclass(frozen=True)
class FrameLight:
    label: str  # white | uv | mixed | dark
    reason: str


class SwitchLog:
    """Switch times as logged (request completed) plus the configured latency."""

    def __init__(
        self, latency_s: float, guard_s: float = 0.002, initial: Light = Light.OFF
    ) -> None:
        self.latency_s = latency_s
        self.guard_s = guard_s
        self._t: list[float] = []
        self._light: list[Light] = []
        self.initial = initial

    def add(self, t: float, light: Light) -> None:
        if self._t and t + self.latency_s < self._t[-1]:
            raise ValueError("switches must be logged in time order")
        self._t.append(t + self.latency_s)
        self._light.append(light)

    def light_at(self, t: float) -> Light:
        i = bisect.bisect_right(self._t, t) - 1
        return self._light[i] if i >= 0 else self.initial

    def label(self, t0: float, exposure_s: float, readout_s: float) -> FrameLight:
        t1 = t0 + readout_s + exposure_s
        lo = bisect.bisect_left(self._t, t0 - self.guard_s)
        hi = bisect.bisect_right(self._t, t1 + self.guard_s)
        before = self.light_at(t0 - self.guard_s)
        changes = [(self._t[i], self._light[i]) for i in range(lo, hi) if self._light[i] != before]
        if changes:
            ts, to = changes[0]
            return FrameLight(
                "mixed",
                f"switch {before.value}->{to.value} effective at {ts:.6f}s within exposure "
                f"[{t0:.6f}, {t1:.6f}]s ±{self.guard_s * 1e3:g} ms",
            )
        return FrameLight(
            LABEL_OF[before], f"{before.value} throughout exposure [{t0:.6f}, {t1:.6f}]s"
        )
