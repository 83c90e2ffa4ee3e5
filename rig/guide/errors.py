"""Exceptions for the guide, each carrying GRBL's own meaning of its code."""

from __future__ import annotations

from rig.devices import DeviceError
from rig.guide.codes import CRITICAL_ALARMS, alarm_meaning, error_meaning


class GrblError(DeviceError):
    """GRBL answered `error:N` to a line."""

    def __init__(self, url: str, code: int, line: str) -> None:
        self.url = url
        self.code = code
        self.line = line
        self.meaning = error_meaning(code)
        super().__init__(f"guide {url}: GRBL error:{code} ({self.meaning}) in reply to {line!r}")


class GrblAlarm(DeviceError):
    """GRBL raised `ALARM:N`, or is locked in its alarm state."""

    def __init__(self, url: str, code: int | None, context: str = "") -> None:
        self.url = url
        self.code = code
        if code is None:
            self.meaning = "locked in alarm state (power-up with homing enabled, or after a reset)"
            head = f"guide {url}: GRBL is {self.meaning}"
            advice = "home() or unlock() to continue"
        else:
            self.meaning = alarm_meaning(code)
            head = f"guide {url}: GRBL ALARM:{code} ({self.meaning})"
            advice = (
                "reset(), then home() or unlock() to continue"
                if code in CRITICAL_ALARMS
                else "home() or unlock() to continue"
            )
        super().__init__(f"{head}{f' {context}' if context else ''}; {advice}")


class GrblReset(DeviceError):
    """GRBL reset (its banner arrived) while a reply was awaited."""
