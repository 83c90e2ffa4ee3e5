"""Per-servo calibration: horn angle ↔ pulse width.

Each servo is mounted by hand, so each has its own pulse for a horizontal horn
(`centre_us`), its own gain, a direction sign (mirror-mounted servos turn the
other way) and a safe pulse window that keeps the horn off the frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from tiltfw.kinematics import Angles3, Unreachable

# RDS3115MG listings: 500-2500 µs over ~180°. pigpio refuses anything outside this.
ABSOLUTE_MIN_US = 500.0
ABSOLUTE_MAX_US = 2500.0


@dataclass(frozen=True)
class ServoCal:
    centre_us: float = 1500.0  # pulse that puts the horn horizontal (horn angle 0)
    us_per_deg: float = 2000.0 / 180.0
    sign: int = 1  # +1: a longer pulse lifts the horn tip; -1 for a mirrored servo
    min_us: float = 900.0
    max_us: float = 2100.0

    def __post_init__(self) -> None:
        if self.sign not in (1, -1):
            raise ValueError(f"servo sign must be 1 or -1, got {self.sign!r}")
        nums = (self.centre_us, self.us_per_deg, self.min_us, self.max_us)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in nums):
            raise ValueError(f"servo calibration needs finite numbers, got {self!r}")
        if self.us_per_deg <= 0:
            raise ValueError("servo us_per_deg must be positive")
        if not ABSOLUTE_MIN_US <= self.min_us < self.max_us <= ABSOLUTE_MAX_US:
            raise ValueError(
                f"servo pulse window {self.min_us}..{self.max_us} µs must lie inside "
                f"{ABSOLUTE_MIN_US:.0f}..{ABSOLUTE_MAX_US:.0f} µs with min < max"
            )
        if not self.min_us <= self.centre_us <= self.max_us:
            raise ValueError(f"servo centre {self.centre_us} µs is outside its window")

    def pulse_for(self, horn_deg: float) -> float:
        return self.centre_us + self.sign * self.us_per_deg * horn_deg

    def horn_for(self, pulse_us: float) -> float:
        return (pulse_us - self.centre_us) / (self.sign * self.us_per_deg)


def pulses_for(angles: Angles3, cals: Sequence[ServoCal]) -> tuple[float, float, float]:
    """Horn angles → pulse widths; a pulse outside its servo's window is unreachable."""
    out = []
    for i, (angle, cal) in enumerate(zip(angles, cals)):
        p = cal.pulse_for(angle)
        if not cal.min_us <= p <= cal.max_us:
            raise Unreachable(
                f"servo {i} would need {p:.0f} µs (horn {angle:.1f}°), outside its "
                f"{cal.min_us:.0f}..{cal.max_us:.0f} µs window",
                leg=i,
            )
        out.append(p)
    return (out[0], out[1], out[2])


def horns_for(pulses: Sequence[float], cals: Sequence[ServoCal]) -> Angles3:
    a = [cal.horn_for(p) for p, cal in zip(pulses, cals)]
    return (a[0], a[1], a[2])
