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
BACKOFF_MAX_S = 1.0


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
    jobs: dict[str, _Job] = field(default_factory=dict)
    frames_skipped: int = 0


class _Job:
    """One reconnect attempt on its own thread."""

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn
        self.done = threading.Event()
        self.device: Any = None
        self.error: Exception | None = None
        self._lock = threading.Lock()
        self._abandoned = False

    @staticmethod
    def start(fn: Callable[[], Any]) -> _Job:
        job = _Job(fn)
        threading.Thread(target=job._run, name="rig-reconnect", daemon=True).start()
        return job

    def _run(self) -> None:
        try:
            dev = self.fn()
        except Exception as e:  # any failure to reopen is one more failed attempt
            self.error = e
            self.done.set()
            return
        with self._lock:
            self.device = dev
            abandoned = self._abandoned
        if abandoned:
            _close_quietly(dev)
        self.done.set()

    def abandon(self) -> None:
        with self._lock:
            self._abandoned = True
            dev = self.device
        if dev is not None and self.done.is_set():
            _close_quietly(dev)


class OutageControl:
    """The gate between the snapshot and the record step: `admit(frame, snap)` is
    True when the frame may be recorded."""

    def __init__(
        self,
        rig: Rig,
        motion: MotionProgram,
        log: SessionLog,
        health: HealthCheck,
        reopener: Reopener | None,
        reconnect_s: float,
        reconnect_after_s: float,
    ) -> None:
        self.rig = rig
        self.motion = motion
        self.log = log
        self.health = health
        self.reopener = reopener
        self.reconnect_s = reconnect_s
        self.reconnect_after_s = reconnect_after_s
        self.outage: _Outage | None = None
        self.outages = 0
        self._lock = threading.Lock()  # admit() on the loop, camera_late() on the watchdog
        self._last_admit: float | None = None

    def admit(self, frame: Frame, snap: Snapshot) -> bool:
        with self._lock:
            self._last_admit = self.rig.clock.now()
            return self._admit(frame, snap)

    def camera_late(self) -> None:
        """Called by the camera watchdog: while a read blocks, the loop cannot judge
        anything, so a frame later than the camera's limit pauses motion from here."""
        with self._lock:
            if self.outage is not None or self._last_admit is None:
                return
            late = self.rig.clock.now() - self._last_admit
            limit = self.health.limits.camera_s
            if late <= limit:
                return
            self.outage = _Outage(self.rig.clock.now(), {"camera"})
            self.outages += 1
            paused = self._pause()
            why = f"camera: no frame for {late:.3f} s (limit {limit:.3g} s)"
            self.log.event("outage", f"{why}; motion paused ({paused})")

    def _admit(self, frame: Frame, snap: Snapshot) -> bool:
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
            self.give_up()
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
        """Reconnecting runs on a thread of its own (a handshake with a frozen device
        takes seconds and the loop keeps reading the camera meanwhile); the new
        driver is installed here, on the loop's thread."""
        if self.reopener is None or dev not in ("robot", "guide"):
            return  # the tilt client reconnects itself; a camera is waited for
        job = o.jobs.get(dev)
        if job is not None:
            if not job.done.is_set():
                return
            del o.jobs[dev]
            if job.error is None:
                self.reopener.install(dev, job.device)
                o.reconnected.add(dev)
                o.delay.pop(dev, None)
                if dev == "robot":
                    self.motion.odometry.rebase()
                self.log.event(
                    "reconnect",
                    f"{dev} reconnected after {now - o.t_start:.2f} s (attempt {o.attempts[dev]})",
                )
                return
            delay = min(BACKOFF_MAX_S, o.delay.get(dev, BACKOFF_FIRST_S / 2) * 2)
            o.delay[dev] = delay
            o.next_attempt[dev] = now + delay
            o.last_error[dev] = f"reconnect attempt {o.attempts[dev]} failed: {job.error}"
            log.info("%s: %s", dev, o.last_error[dev])
            return
        d = verdict.of(dev)
        failed = d is not None and d.error is not None
        if not failed and now - o.t_start < self.reconnect_after_s:
            return
        if now < o.next_attempt.get(dev, 0.0):
            return
        o.attempts[dev] = o.attempts.get(dev, 0) + 1
        o.jobs[dev] = _Job.start(lambda: self.reopener.open(dev) if self.reopener else None)

    def give_up(self) -> None:
        """Close whatever a reconnect still in flight opens: the sweep is ending."""
        if self.outage is not None:
            for job in self.outage.jobs.values():
                job.abandon()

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


class Reopener:
    """Reopen a real device through its opener. `open` runs on a reconnect thread:
    it closes the old driver on yet another thread (closing a frozen link can take
    seconds, and a device that serves one client, such as a locked serial port,
    only frees up once it is closed, so the first attempts may fail and are
    retried with backoff), then opens a new one. `install` swaps it into the rig."""

    def __init__(self, rig: Rig, cfg: Any, robot_cfg: Any) -> None:
        self.rig = rig
        self.cfg = cfg
        self.robot_cfg = robot_cfg
        self._closing: set[int] = set()  # old drivers being closed, each once

    def open(self, dev: str) -> Any:
        from rig.rig import open_device

        old: Any = getattr(self.rig, dev)
        if id(old) not in self._closing:
            self._closing.add(id(old))
            threading.Thread(target=_close_quietly, args=(old,), daemon=True).start()
        if dev == "robot":
            return open_device(self.robot_cfg.kind, self.robot_cfg, self.rig.clock)
        if dev == "guide":
            return open_device("guide", self.cfg.guide, self.rig.clock)
        raise DeviceError(f"{dev}: nothing to reopen")

    def install(self, dev: str, new: Any) -> None:
        self._closing.discard(id(getattr(self.rig, dev)))
        setattr(self.rig, dev, new)


class CameraWatchdog:
    """A thread that asks `control.camera_late()` a few times per camera limit, so a
    camera that stops delivering frames pauses motion within about its limit, even
    though the capture loop is stuck in its read. It never touches the camera."""

    def __init__(self, control: OutageControl) -> None:
        self.control = control
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-camera-watchdog", daemon=True)

    def start(self) -> CameraWatchdog:
        self._thread.start()
        return self

    def _run(self) -> None:
        period = max(0.005, self.control.health.limits.camera_s / 4)
        while not self._stop.wait(period):
            try:
                self.control.camera_late()
            except Exception as e:  # the watchdog must outlive a device's failure
                log.error("camera watchdog: %s", e)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    def __enter__(self) -> CameraWatchdog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _close_quietly(dev: Any) -> None:
    with contextlib.suppress(Exception):
        dev.close()
