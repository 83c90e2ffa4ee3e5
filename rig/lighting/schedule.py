"""Light schedule and the per-frame light label decided from switch timestamps.

Row r of a rolling-shutter frame starting at t exposes [t + r*readout/H, + exposure];
the frame as a whole spans [t, t + readout + exposure]. A switch that becomes
effective inside that span (widened by a guard for latency uncertainty) lights
some rows one way and others the other way: the frame is mixed.
"""

from __future__ import annotations

import bisect
import threading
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
    source: str = "switch_timestamps"  # or "image" where the image overruled them
    dropped_before: int = 0  # frames the camera dropped just before this one
    edge_t: float | None = None  # a light change the image pinned down (s), if any
    edge_light: Light | None = None  # the light after that change
    edge_precise: bool = False  # from the ramp against references (else the row colours)


class SwitchLog:
    """Switch requests as logged (the time the request completed) and the current
    estimate of the request-to-LED latency: a switch is effective `latency_s` after
    its request. The estimate may change during a sweep (the closed loop measures it),
    so effective times are computed when asked, never stored. Safe to add from one
    thread (the light scheduler's) while another (the capture loop) labels."""

    def __init__(
        self, latency_s: float, guard_s: float = 0.002, initial: Light = Light.OFF
    ) -> None:
        self.latency_s = latency_s
        self.guard_s = guard_s
        self._t: list[float] = []
        self._light: list[Light] = []
        self.initial = initial
        self._lock = threading.Lock()

    def add(self, t: float, light: Light) -> None:
        with self._lock:
            if self._t and t < self._t[-1]:
                raise ValueError("switches must be logged in time order")
            self._t.append(t)
            self._light.append(light)

    def __len__(self) -> int:
        return len(self._t)

    def requests(self, t_from: float, t_to: float) -> list[tuple[float, Light]]:
        """The requests logged in [t_from, t_to]."""
        with self._lock:
            lo = bisect.bisect_left(self._t, t_from)
            hi = bisect.bisect_right(self._t, t_to)
            return list(zip(self._t[lo:hi], self._light[lo:hi], strict=True))

    def _light_at(self, t: float) -> Light:
        i = bisect.bisect_right(self._t, t - self.latency_s) - 1
        return self._light[i] if i >= 0 else self.initial

    def light_at(self, t: float) -> Light:
        with self._lock:
            return self._light_at(t)

    def label(self, t0: float, exposure_s: float, readout_s: float) -> FrameLight:
        t1 = t0 + readout_s + exposure_s
        lat, guard = self.latency_s, self.guard_s
        with self._lock:
            lo = bisect.bisect_left(self._t, t0 - guard - lat)
            hi = bisect.bisect_right(self._t, t1 + guard - lat)
            before = self._light_at(t0 - guard)
            changes = [
                (self._t[i] + lat, self._light[i])
                for i in range(lo, hi)
                if self._light[i] != before
            ]
        if changes:
            ts, to = changes[0]
            return FrameLight(
                "mixed",
                f"switch {before.value}->{to.value} effective at {ts:.6f}s within exposure "
                f"[{t0:.6f}, {t1:.6f}]s ±{guard * 1e3:g} ms",
            )
        return FrameLight(
            LABEL_OF[before], f"{before.value} throughout exposure [{t0:.6f}, {t1:.6f}]s"
        )
