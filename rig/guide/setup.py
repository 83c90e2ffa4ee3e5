"""GRBL settings from the config: plan them, diff them against the board's `$$`,
write the changed ones, read `$$` again to verify. Used by `rig guide setup`.

The guide is GRBL's Z axis (its moves are `Z` words), so the axis settings are
GRBL 1.1's Z numbers (gnea/grbl `doc/markdown/settings.md`): `$102` steps/mm,
`$112` max rate (mm/min), `$122` acceleration (mm/s²), `$132` max travel (mm).
The masks `$3` (direction invert) and `$23` (homing direction invert) are per
axis bit masks, X = 1, Y = 2, Z = 4: only the Z bit is changed, the board's X/Y
bits are kept. Flags `$20` soft limits, `$21` hard limits, `$22` homing.

What GRBL does with a `$n=value` line (settings.c `settings_store_global_setting`)
decides the order of the writes: `$20=1` is refused while `$22=0` (error:10), and
`$102 × $112` may not exceed 30 kHz of steps at any moment (error:12), so `$22`
goes before `$20`, and of `$102`/`$112` the one that shrinks goes first.

Values are written as `$$` prints them (3 decimals, integers for integer
settings), so "already equal" and "verified" compare the same text GRBL shows.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from rig.config import GuideConfig
from rig.devices import DeviceError

Z_BIT = 4  # bit 2 of GRBL's axis masks

# settings GRBL prints (and takes) as integers; report.c report_util_uint8_setting
INTEGER_SETTINGS = frozenset({0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32})


@dataclass(frozen=True)
class Planned:
    number: int
    value: float
    what: str  # "Z steps/mm"
    why: str  # "200 steps × 16 microsteps / 5 mm lead"


@dataclass(frozen=True)
class Change:
    number: int
    old: float | None  # None: the board did not report it
    new: float
    what: str
    why: str

    @property
    def line(self) -> str:
        return setting_line(self.number, self.new)


class SettingsLink(Protocol):
    """What the setup needs of a connected guide (GrblGuide has it)."""

    url: str

    def command(self, line: str, timeout_s: float | None = None) -> None: ...

    def read_settings(self) -> dict[int, float]: ...


class SetupError(DeviceError):
    pass


def format_value(number: int, value: float) -> str:
    """A setting's value as GRBL 1.1's `$$` prints it."""
    if number in INTEGER_SETTINGS:
        return f"{round(value):d}"
    text = f"{value:.3f}"
    return "0.000" if text == "-0.000" else text


def setting_line(number: int, value: float) -> str:
    """The exact line GRBL 1.1 takes: `$102=640.000` (no spaces; the LF is the codec's)."""
    if not 0 <= number <= 255:
        raise ValueError(f"GRBL setting ${number} does not exist (0..255)")
    if value < 0:
        raise ValueError(f"${number}={value}: GRBL refuses negative values (error:4)")
    return f"${number}={format_value(number, value)}"


def _mask(current: float | None, on: bool) -> float:
    bits = int(current or 0)
    return float(bits | Z_BIT if on else bits & ~Z_BIT)


def plan(cfg: GuideConfig, current: Mapping[int, float]) -> list[Planned]:
    """Every setting the config decides, with where its value comes from."""
    lead = f"{cfg.screw_lead_mm:g} mm lead"
    return [
        Planned(
            102,
            cfg.steps_per_mm,
            "Z steps/mm",
            f"{cfg.motor_steps_per_rev} steps/rev × {cfg.microsteps} microsteps / {lead}",
        ),
        Planned(112, cfg.speed_mm_s * 60.0, "Z max rate, mm/min", f"speed_mm_s {cfg.speed_mm_s:g}"),
        Planned(
            122,
            cfg.acceleration_mm_s2,
            "Z acceleration, mm/s²",
            f"acceleration_mm_s2 {cfg.acceleration_mm_s2:g}",
        ),
        Planned(132, cfg.travel_mm, "Z max travel, mm", f"travel_mm {cfg.travel_mm:g}"),
        Planned(
            3,
            _mask(current.get(3), cfg.invert_direction),
            "direction invert mask",
            f"invert_direction {str(cfg.invert_direction).lower()} (Z bit)",
        ),
        Planned(22, float(cfg.homing), "homing cycle", f"homing {str(cfg.homing).lower()}"),
        Planned(
            23,
            _mask(current.get(23), cfg.homing_direction == "down"),
            "homing direction invert mask",
            f"homing_direction {cfg.homing_direction} (Z bit)",
        ),
        Planned(
            21, float(cfg.hard_limits), "hard limits", f"hard_limits {str(cfg.hard_limits).lower()}"
        ),
        Planned(
            20, float(cfg.soft_limits), "soft limits", f"soft_limits {str(cfg.soft_limits).lower()}"
        ),
    ]


def diff(planned: list[Planned], current: Mapping[int, float]) -> list[Change]:
    """The settings whose printed value differs from the board's, in a write order
    GRBL accepts (see the module doc)."""
    changes = [
        Change(p.number, current.get(p.number), p.value, p.what, p.why)
        for p in planned
        if p.number not in current
        or format_value(p.number, current[p.number]) != format_value(p.number, p.value)
    ]
    return _ordered(changes)


def _ordered(changes: list[Change]) -> list[Change]:
    def rank(c: Change) -> tuple[int, int]:
        if c.number in (102, 112):
            # the shrinking one first keeps steps/mm × rate within the limit throughout
            shrinks = c.old is not None and c.new < c.old
            return (0, 0 if shrinks else 1)
        order = {22: 1, 20: 2}  # homing on before soft limits on
        return (order.get(c.number, 0), 2)

    return sorted(changes, key=rank)


def write(link: SettingsLink, changes: list[Change]) -> dict[int, float]:
    """Send each change and wait for its `ok` (GrblError names the line GRBL refused),
    then re-read `$$`; SetupError if any setting reads back otherwise. Returns the
    settings read back."""
    for c in changes:
        link.command(c.line)
    after = link.read_settings()
    wrong = [
        f"${c.number} reads {format_value(c.number, after[c.number])}, "
        f"wrote {format_value(c.number, c.new)}"
        if c.number in after
        else f"${c.number} missing from $$"
        for c in changes
        if c.number not in after
        or format_value(c.number, after[c.number]) != format_value(c.number, c.new)
    ]
    if wrong:
        raise SetupError(f"guide {link.url}: GRBL did not keep the settings: {'; '.join(wrong)}")
    return after


__all__ = [
    "Change",
    "Planned",
    "SettingsLink",
    "SetupError",
    "diff",
    "format_value",
    "plan",
    "setting_line",
    "write",
]
