"""The PC-side dead-man timer and wrap-free counters shared by the robot drivers.

Neither the e-puck2 nor the Khepera IV has a watchdog: the last speed persists
after the PC disappears. So the driver remembers when the caller last refreshed
a command and sends a stop itself once that is older than `timeout_s`.
"""

from __future__ import annotations


class DeadMan:
    """Pure timing logic; the driver thread asks it on every cycle."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"dead-man timeout must be > 0 s, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self._last_refresh: float | None = None

    def refresh(self, now: float) -> None:
        self._last_refresh = now

    def disarm(self) -> None:
        """After a stop there is nothing to guard until the next moving command."""
        self._last_refresh = None

    def expired(self, now: float) -> bool:
        return self._last_refresh is not None and now - self._last_refresh > self.timeout_s


class WrapCounter:
    """Turns a wrapping `bits`-wide signed counter into a continuous count.

    The e-puck2's binary step counters are int16: at 1000 steps/s they wrap every
    ~33 s in one direction. Each new raw value is taken as the shortest signed step
    from the previous one, which is right as long as the counter is read at least
    once per half wrap (16 s at full speed for int16): the driver polls at tens
    of Hz and fails the link after a few seconds of silence, far inside that.
    """

    def __init__(self, bits: int) -> None:
        self._mod = 1 << bits
        self._half = 1 << (bits - 1)
        self._last: int | None = None
        self.total = 0

    def update(self, raw: int) -> int:
        if self._last is not None:
            delta = (raw - self._last + self._half) % self._mod - self._half
            self.total += delta
        self._last = raw
        return self.total
