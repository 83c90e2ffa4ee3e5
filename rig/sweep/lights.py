"""How the sweep switches the lights with the frames.

A `LightControl` decides when to request each switch and keeps the `SwitchLog`
the labeller reads. The capture loop tells it when a frame has been read (and
how it was labelled) and never waits on it beyond that call.

- `PhaseLockedLights` (`[lights] control = "phase_locked"`, the default) aims
  every switch at the middle of the dark gap before the frame it is for,
  requested ahead by the latency (rig.lighting.phase), and keeps the latency
  up to date from the light changes the image pins down. Its timing logic is
  the pure `PhaseLockedSchedule`; a thread drives it on real hardware, and in
  simulation the requests are executed at their virtual times, so a simulated
  sweep stays identical run to run.
- `FrameLockedLights` (`"frame_locked"`) requests the switch for frame i+1 as
  soon as frame i has been read: it lands in time only when the latency fits
  the gap after the delivery (see checks.timing_warnings).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from rig.clock import Clock
from rig.devices import Frame, Light, Lights, LightSwitch
from rig.lighting.phase import (
    CameraTiming,
    LatencyTracker,
    PhaseLockedSchedule,
    SwitchRequest,
    gap_advice,
)
from rig.lighting.schedule import FrameLight, SwitchLog, scheduled_light

if TYPE_CHECKING:
    from rig.config import RigConfig
    from rig.rig import Rig
    from rig.sweep.record import SessionLog

OnSwitch = Callable[[LightSwitch], None]


class OnEstimate(Protocol):
    def __call__(
        self, t: float, latency_s: float, jitter_s: float, period_s: float, **extra: object
    ) -> None: ...


class LightControl(Protocol):
    switches: SwitchLog
    warnings: list[str]

    def begin(self) -> None:
        """Switch to the first frame's light before the first frame is read."""
        ...

    def frame_read(self, frame: Frame) -> int:
        """Frame `frame` has been read (before labelling): returns the frames the
        camera dropped before it."""
        ...

    def after_frame(self, index: int, frame: Frame, light: FrameLight) -> None:
        """Frame number `index` (0-based, in this sweep) has been read and labelled."""
        ...

    def close(self) -> None: ...


class FrameLockedLights:
    """The switch for frame i+1 is requested as soon as frame i has been read:
    it lands in time only when the request-to-LED latency fits the gap between
    one frame's readout and the next exposure (see checks.timing_warnings)."""

    def __init__(
        self,
        lights: Lights,
        every_n_frames: int,
        latency_s: float,
        on_switch: OnSwitch,
        period_s: float = 1 / 30,
        guard_s: float = 0.002,
    ) -> None:
        self.lights = lights
        self.every_n = every_n_frames
        self.switches = SwitchLog(latency_s, guard_s)
        self.on_switch = on_switch
        self.current: Light | None = None
        self.warnings: list[str] = []
        self._drops = _DropCounter(period_s)

    def _set(self, light: Light) -> None:
        sw = self.lights.set(light)
        self.switches.add(sw.t, sw.light)
        self.on_switch(sw)
        self.current = light

    def begin(self) -> None:
        self._set(scheduled_light(0, self.every_n))

    def frame_read(self, frame: Frame) -> int:
        return self._drops.observe(frame.seq, frame.t)

    def after_frame(self, index: int, frame: Frame, light: FrameLight | None = None) -> None:
        nxt = scheduled_light(index + 1, self.every_n)
        if nxt != self.current:
            self._set(nxt)

    def close(self) -> None:
        pass


class _DropCounter:
    def __init__(self, period_s: float) -> None:
        from rig.lighting.phase import FrameClock

        self.clock = FrameClock(period_s)

    def observe(self, seq: int, t: float) -> int:
        return self.clock.observe(seq, t)


class PhaseLockedLights:
    """Switches aimed at mid-gap, the latency tracked from the images.

    `realtime=True` runs the schedule on a thread against the real clock;
    otherwise (a virtual clock) every request due before the next frame's
    readout ends is executed at its own virtual time right after a frame is read."""

    def __init__(
        self,
        lights: Lights,
        clock: Clock,
        timing: CameraTiming,
        every_n_frames: int,
        latency_s: float,
        jitter_s: float,
        on_switch: OnSwitch,
        on_estimate: OnEstimate | None = None,
        *,
        realtime: bool,
        warmup: int = 6,
    ) -> None:
        self.lights = lights
        self.clock = clock
        self.timing = timing
        self.every_n = every_n_frames
        self.tracker = LatencyTracker(latency_s, jitter_s)
        self.schedule = PhaseLockedSchedule(timing, every_n_frames, self.tracker, warmup=warmup)
        self.switches = SwitchLog(latency_s, guard_s=max(0.002, 2 * jitter_s))
        self.on_switch = on_switch
        self.on_estimate = on_estimate
        self.warnings: list[str] = []
        self.realtime = realtime
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._mixed: dict[int, bool] = {}  # frame number -> labelled mixed
        self._pending: list[tuple[float, SwitchRequest]] = []  # sent, landing not yet known
        self._frame_t: dict[int, float] = {}  # frame number -> exposure start
        self._measured: set[int] = set()  # frames whose switch was measured exactly
        self._clean: set[str] = set()  # lights seen pure by both sources
        self._last_k = -1
        self._warned = False

    # --- the capture thread's side ---------------------------------------------------

    def begin(self) -> None:
        self._send(SwitchRequest(self.clock.now(), 0, self.schedule.start(), self.clock.now()))
        if self.realtime:
            self._thread = threading.Thread(target=self._run, name="rig-lights", daemon=True)
            self._thread.start()

    def frame_read(self, frame: Frame) -> int:
        with self._cond:
            dropped = self.schedule.frame(frame.seq, frame.t)
            self._last_k = self.schedule.frames.k
            self._cond.notify()
        return dropped

    def after_frame(self, index: int, frame: Frame, light: FrameLight) -> None:
        if self._error is not None:
            raise self._error
        with self._cond:
            self._learn(frame, light)
            self._cond.notify()
        if not self.realtime:
            self._run_virtual()

    def close(self) -> None:
        """Stop the thread: no request goes out after this returns (the safe stop
        switches the lights off next, and nothing may switch one back on)."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    # --- the closed loop ---------------------------------------------------------------

    def _learn(self, frame: Frame, light: FrameLight) -> None:
        k = self._last_k
        if light.source == "switch_timestamps" and light.label in ("white", "uv"):
            self._clean.add(light.label)  # the row check has a reference of it now
        elif k >= 12 and len(self._clean) < 2:
            self.schedule.begin_warmup()
        self._mixed[k] = light.label == "mixed"
        self._mixed.pop(k - 64, None)
        sched, tr = self.schedule, self.tracker
        if light.edge_t is not None and light.edge_light is not None:
            got = sched.measured(light.edge_t, light.edge_light)
            if got is not None:
                # the switch for this frame (landed late) or the next (landed early)
                self._measured.update((k, k + 1))
                self.switches.latency_s = tr.mean_s
                if self.on_estimate is not None:
                    self.on_estimate(
                        self.clock.now(),
                        tr.mean_s,
                        tr.jitter_s,
                        sched.frames.period_s,
                        measured_s=got,
                        samples=tr.samples,
                        spill_rate=tr.spill_rate,
                    )
        self._frame_t[k] = frame.t
        self._frame_t.pop(k - 64, None)
        still: list[tuple[float, SwitchRequest]] = []
        t = self.timing
        span = self.every_n * sched.frames.period_s
        leak = 0.06 * t.exposure_s  # what the image cannot see at a frame's edge
        for t_sent, req in self._pending:
            if req.frame > k:
                still.append((t_sent, req))
                continue
            before, after = self._frame_t.get(req.frame - 1), self._frame_t.get(req.frame)
            if self._mixed.get(req.frame - 1, False) or self._mixed.get(req.frame, False):
                if req.frame not in self._measured:
                    tr.spilled_unmeasured()
            elif before is not None and after is not None:
                lo = before + t.exposure_s + t.readout_s - leak - t_sent
                tr.landed_between(lo, after + leak - t_sent, span)
        self._pending = still
        self._measured = {f for f in self._measured if f > k - 64}
        self.switches.guard_s = max(0.002, 2 * tr.jitter_s)
        if not self._warned and tr.resolved >= 60:
            self._warn_if_spilling()

    def _warn_if_spilling(self) -> None:
        """Once a sweep, when switches keep landing in frames: what fits instead."""
        sched, tr = self.schedule, self.tracker
        spilled = round(tr.spill_rate * tr.resolved)
        if spilled < 5 or tr.spill_rate / self.every_n <= 0.03:
            return
        self._warned = True
        head = (
            f"{spilled} of the last {tr.resolved} light switches landed inside a frame "
            f"(latency {tr.mean_s * 1e3:.2f} ms, measured from {tr.samples} mixed frames)"
        )
        if tr.spill_rate > 0.5:
            self.warnings.append(
                f"{head}: the latency is not locked yet; measure it with "
                "`rig lights calibrate --config ... --write ...`"
            )
            return
        timing = CameraTiming(sched.frames.period_s, self.timing.exposure_s, self.timing.readout_s)
        advice = gap_advice(timing, tr.jitter_s, self.every_n)
        if advice is not None:
            self.warnings.append(f"{head}: {advice}")

    # --- executing the schedule ------------------------------------------------------

    def _send(self, req: SwitchRequest, at: float | None = None) -> None:
        """Send outside the lock (the capture thread never waits on a USB transfer);
        close() joins the thread, so once it returns no request is in flight."""
        set_at = getattr(self.lights, "set_at", None)
        if at is not None and set_at is not None:
            sw: LightSwitch = set_at(req.light, at)
        else:
            sw = self.lights.set(req.light)
        with self._cond:
            self.schedule.sent(req, sw.t)
            if req.frame > 0:
                self._pending.append((sw.t, req))
        self.switches.add(sw.t, sw.light)
        self.on_switch(sw)

    def _run_virtual(self) -> None:
        sched = self.schedule
        # every request that could touch the next frame must be in before it is rendered
        t = self.timing
        horizon = sched.frames.predict(sched.frames.k + 1) + t.exposure_s + t.readout_s
        horizon += t.period_s / 2
        cursor = self.clock.now()
        while True:
            req = sched.next_request(cursor)
            if req is None or req.t >= horizon:
                return
            if getattr(self.lights, "set_at", None) is None and req.t > self.clock.now():
                self.clock.sleep(req.t - self.clock.now())
            self._send(req, at=req.t)
            cursor = req.t

    def _run(self) -> None:
        """The real-time driver: sleep until the next request is due, send it."""
        try:
            while True:
                with self._cond:
                    if self._stop:
                        return
                    now = self.clock.now()
                    req = self.schedule.next_request(now)
                    if req is None:
                        self._cond.wait(0.05)
                        continue
                    if req.t > now:
                        # woken early by a new frame: plan again with it
                        self._cond.wait(min(req.t - now, 0.05))
                        if self._stop or self.clock.now() < req.t:
                            continue
                self._send(req)  # _stop was False under the lock: close() joins after
        except BaseException as e:  # reported on the capture thread by after_frame
            self._error = e


def choose_light_control(
    cfg: RigConfig, rig: Rig, log: SessionLog, *, realtime: bool
) -> LightControl:
    """The light control `[lights] control` names, wired to the session log."""
    li, cam = cfg.lights, cfg.camera
    latency_s, jitter_s = li.latency_ms / 1e3, li.jitter_ms / 1e3
    period_s = 1.0 / cam.fps
    if li.control == "frame_locked":
        fl = FrameLockedLights(rig.lights, li.every_n_frames, latency_s, lambda sw: None, period_s)
        fl.on_switch = lambda sw: log.switch(sw, fl.switches.latency_s)
        return fl
    timing = CameraTiming(period_s, cam.exposure_ms / 1e3, cam.readout_ms / 1e3)
    pl = PhaseLockedLights(
        rig.lights,
        rig.clock,
        timing,
        li.every_n_frames,
        latency_s,
        jitter_s,
        lambda sw: None,
        log.light_estimate,
        realtime=realtime,
    )
    pl.on_switch = lambda sw: log.switch(sw, pl.switches.latency_s)
    return pl
