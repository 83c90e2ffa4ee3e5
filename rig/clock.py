"""Injected time: everything that sleeps or stamps takes a Clock.

Rig time (what every `t` field of a session holds) is the clock's own: CLOCK_MONOTONIC
on the real rig, virtual seconds from 0 in simulation. A session also records its
epoch, the UTC time at rig time 0, so its MCAP log times are real dates
(log_time = epoch_ns + t · 1e9) and Foxglove shows when it was recorded, not 1970.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Protocol

# Simulated sessions start at 2025-01-01T00:00:00Z plus one day per seed (modulo 10000
# days): fixed, so the same seed gives the same bytes, and sessions of different seeds
# opened together in Foxglove do not overlap.
SIM_EPOCH_NS = 1_735_689_600 * 1_000_000_000
_DAY_NS = 86_400 * 1_000_000_000
_SEED_DAYS = 10_000


def sim_epoch_ns(seed: int) -> int:
    """UTC ns at virtual time 0 of a simulated sweep with `seed`."""
    return SIM_EPOCH_NS + (int(seed) % _SEED_DAYS) * _DAY_NS


def monotonic_epoch_ns() -> int:
    """UTC ns at CLOCK_MONOTONIC 0, as of now (NTP may slew it by milliseconds over a
    sweep; rig time itself stays monotonic)."""
    return time.time_ns() - time.monotonic_ns()


def session_epoch_ns(session: Mapping[str, str]) -> int:
    """The epoch of a session from its rig.session record: the seed's for a simulated
    one, the wall clock's offset to CLOCK_MONOTONIC for one recorded on the rig."""
    if str(session.get("sim", "")).lower() == "true":
        try:
            return sim_epoch_ns(int(str(session.get("seed") or 0)))
        except ValueError:
            return SIM_EPOCH_NS
    return monotonic_epoch_ns()


class Clock(Protocol):
    def now(self) -> float:
        """Monotonic seconds."""
        ...

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """Wall time on CLOCK_MONOTONIC, the clock V4L2 stamps camera buffers with."""

    def __init__(self) -> None:
        self.epoch_ns = monotonic_epoch_ns()

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock:
    """Virtual time: sleeping advances it instantly, so a simulated sweep runs
    as fast as the renderer allows and is identical from run to run."""

    def __init__(self, start: float = 0.0, epoch_ns: int = SIM_EPOCH_NS) -> None:
        self._t = float(start)
        self.epoch_ns = epoch_ns

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._t += seconds

    def advance_to(self, t: float) -> None:
        if t > self._t:
            self._t = t
