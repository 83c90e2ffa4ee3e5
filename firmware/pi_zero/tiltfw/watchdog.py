"""Dead-man timer for the controlling client: no valid message for `timeout_s` → trip."""

from __future__ import annotations

IDLE = "idle"  # nobody controls the platform: nothing to watch
OK = "ok"
TRIPPED = "tripped"  # the controller went quiet; the platform levelled and control was released


class Watchdog:
    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.state = IDLE
        self.trips = 0
        self.last_valid: float | None = None
        self.tripped_at: float | None = None

    def arm(self, now: float) -> None:
        self.state = OK
        self.last_valid = now

    def feed(self, now: float) -> None:
        if self.state == OK:
            self.last_valid = now

    def disarm(self) -> None:
        self.state = IDLE

    def expired(self, now: float) -> bool:
        return (
            self.state == OK
            and self.last_valid is not None
            and now - self.last_valid > self.timeout_s
        )

    def trip(self, now: float) -> None:
        self.state = TRIPPED
        self.trips += 1
        self.tripped_at = now
