"""Acting on health: pause, reconnect, resume, or give up.

When the health step finds a device unhealthy the sweep pauses motion (robot
stopped, tilt level), records an `outage` event and stops recording frames (a
frame is never recorded beside a stale state). A stale link that is still
open gets `reconnect_after_s` to recover by itself (a Wi-Fi stall); a failed
or still-stale link is then closed and reopened through its opener, with
backoff, for up to `[sweep] reconnect_s`. Once every device is healthy again a
`resume` event is recorded and the coverage path continues from the waypoint
it paused at. Otherwise DeviceOutage (naming the device) ends the sweep, whose
exit path stops the rig safely.

The tilt client reconnects by itself, and a camera has nothing to reopen: both
are waited for, within the same deadline.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rig.devices import DeviceError, Frame
from rig.rig import Rig
from rig.sweep.health import HealthCheck, Verdict
from rig.sweep.motion import MotionProgram
from rig.sweep.record import SessionLog
from rig.sweep.steps import Snapshot

log = logging.getLogger(__name__)

BACKOFF_FIRST_S = 0.1
BACKOFF_MAX_S = 2.0

Reopen = Callable[[str], None]  # reopen one device ("robot", "guide") or raise


class DeviceOutage(DeviceError):
    """A device stayed unhealthy past `[sweep] reconnect_s`."""


@dataclass
class _Outage:
    t_start: float
    devices: set[str]
    next_attempt: dict[str, float] = field(default_factory=dict)
    delay: dict[str, float] = field(default_factory=dict)
    attempts: dict[str, int] = field(default_factory=dict)
    reconnected: set[str] = field(default_factory=set)
    last_error: dict[str, str] = field(default_factory=dict)
    frames_skipped: int = 0


class OutageControl:
    """The gate between the snapshot and the record step: `admit(frame, snap)` is
    True when the frame may be recorded."""

    def __init__(
        self,
        rig: Rig,
        motion: MotionProgram,
        log: SessionLog,
        health: HealthCheck,
        reopen: Reopen | None,
        reconnect_s: float,
        reconnect_after_s: float,
    ) -> None:
        self.rig = rig
        self.motion = motion
        self.log = log
        self.health = health
        self.reopen = reopen
        self.reconnect_s = reconnect_s
        self.reconnect_after_s = reconnect_after_s
        self.outage: _Outage | None = None
        self.outages = 0

    def admit(self, frame: Frame, snap: Snapshot) -> bool:
        verdict = self.health.judge(frame, snap)
        if self.outage is None:
            if verdict.healthy:
                return True
            self._begin(verdict)
        o = self.outage
        assert o is not None
        bad = {d.device for d in verdict.unhealthy}
        if not bad:
            self._resume(o)
            return True
        o.frames_skipped += 1
        o.devices |= bad
        now = self.rig.clock.now()
        if now - o.t_start > self.reconnect_s:
            worst = sorted(bad)[0]
            d = verdict.of(worst)
            why = o.last_error.get(worst) or (d.describe() if d else worst)
            raise DeviceOutage(
                f"{worst} unhealthy for {now - o.t_start:.1f} s, longer than "
                f"[sweep] reconnect_s = {self.reconnect_s:g} s ({why})"
            )
        for dev in sorted(bad):
            self._maybe_reconnect(o, dev, verdict, now)
        return False

    def _begin(self, verdict: Verdict) -> None:
        now = self.rig.clock.now()
        self.outage = _Outage(now, {d.device for d in verdict.unhealthy})
        self.outages += 1
        paused = self._pause()
        what = "; ".join(d.describe() for d in verdict.unhealthy)
        self.log.event("outage", f"{what}; motion paused ({paused})")

    def _pause(self) -> str:
        """Stop the robot and level the tilt, each best effort (the unhealthy one may
        not listen; the robot's dead-man stops it anyway once commands cease)."""
        done = []
        with contextlib.suppress(DeviceError):
            self.rig.robot.stop()
            done.append("robot stopped")
        if self.rig.tilt is not None:
            with contextlib.suppress(DeviceError):
                self.rig.tilt.level()
                done.append("tilt levelling")
        return ", ".join(done) or "no device answered"

    def _maybe_reconnect(self, o: _Outage, dev: str, verdict: Verdict, now: float) -> None:
        if self.reopen is None or dev not in ("robot", "guide"):
            return  # the tilt client reconnects itself; a camera is waited for
        d = verdict.of(dev)
        failed = d is not None and d.error is not None
        if not failed and now - o.t_start < self.reconnect_after_s:
            return
        if now < o.next_attempt.get(dev, 0.0):
            return
        o.attempts[dev] = o.attempts.get(dev, 0) + 1
        try:
            self.reopen(dev)
        except Exception as e:  # any failure to reopen is one more failed attempt
            delay = min(BACKOFF_MAX_S, o.delay.get(dev, BACKOFF_FIRST_S / 2) * 2)
            o.delay[dev] = delay
            o.next_attempt[dev] = self.rig.clock.now() + delay
            o.last_error[dev] = f"reconnect attempt {o.attempts[dev]} failed: {e}"
            log.info("%s: %s", dev, o.last_error[dev])
            return
        o.reconnected.add(dev)
        o.delay.pop(dev, None)
        if dev == "robot":
            self.motion.odometry.rebase()
        self.log.event(
            "reconnect",
            f"{dev} reconnected after {self.rig.clock.now() - o.t_start:.2f} s "
            f"(attempt {o.attempts[dev]})",
        )

    def _resume(self, o: _Outage) -> None:
        self.outage = None
        f = self.motion.follower
        pose = self.motion.odometry.pose
        how = f"reconnected {', '.join(sorted(o.reconnected))}" if o.reconnected else "recovered"
        self.log.event(
            "resume",
            f"{', '.join(sorted(o.devices))} healthy again after "
            f"{self.rig.clock.now() - o.t_start:.2f} s ({how}; {o.frames_skipped} frames "
            f"not recorded); coverage path resumed at waypoint {f.index} of {len(f.path)} "
            f"from ({pose.x_mm:.0f}, {pose.y_mm:.0f}) mm",
        )


def device_reopener(rig: Rig, cfg: Any, robot_cfg: Any) -> Reopen:
    """Reopen a real device through its opener. The old driver is closed on a
    thread of its own: closing a frozen link can take seconds, and a device that
    serves one client (a locked serial port) only frees up once it is closed, so
    the first attempts may fail and are retried with backoff."""
    from rig.rig import open_device

    closing: set[int] = set()  # drivers being closed, so each is closed once

    def reopened(old: Any, open_new: Callable[[], Any]) -> Any:
        if id(old) not in closing:
            closing.add(id(old))
            threading.Thread(target=_close_quietly, args=(old,), daemon=True).start()
        new = open_new()
        closing.discard(id(old))
        return new

    def reopen(dev: str) -> None:
        if dev == "robot":
            rig.robot = reopened(
                rig.robot, lambda: open_device(robot_cfg.kind, robot_cfg, rig.clock)
            )
        elif dev == "guide":
            rig.guide = reopened(rig.guide, lambda: open_device("guide", cfg.guide, rig.clock))
        else:
            raise DeviceError(f"{dev}: nothing to reopen")

    return reopen


def _close_quietly(dev: Any) -> None:
    with contextlib.suppress(Exception):
        dev.close()
