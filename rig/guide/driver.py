"""LinearGuide over GRBL 1.1 (an Arduino UNO driving the guide's stepper).

Threads: a reader turns received bytes into events and keeps the latest status;
a control thread polls `?` at `poll_hz` (default 5 Hz, the rate the hardware notes
advise) and runs the continuous-move follower; waits and stops add on-demand
queries, at most one per 50 ms. Callers' line commands are send-one-wait-for-reply
under a lock, GRBL's safe streaming mode (128-byte RX buffer, one reply per line).

Coordinates. GRBL's machine space after homing is [-$132, 0] (it homes to the +Z
end unless $23 says otherwise, and without HOMING_FORCE_SET_ORIGIN that end is
MPos 0). The rig's z is 0..travel, 0 = lowest camera, +Z up, so
    z = MPos_Z + offset,  offset = $132 with homing on ($22=1), else 0,
where with homing off GRBL counts from wherever the carriage stood at power-up:
park it at the bottom. With homing on but only `$X` (no `$H`) GRBL counts from
power-up too, so z is only right after `home()` (guide.home_on_connect = true).
All moves are G53 (machine coordinates), so a G10/G92 work offset a user set at
a terminal cannot shift the camera.

Two ways to move:
- `line_to(z)`: one absolute `G90 G21 G53 G1 Z.. F..`, queued FIFO behind earlier
  ones like any G-code stream; `ok` means queued. For `rig guide move` and
  step-and-shoot programs. `wait_idle()` then sends `G4 P0.01`, whose `ok`
  comes only after every queued move has finished, and confirms with a fresh `?`.
- `move_to(z)` (the LinearGuide method, used by sweeps): latest-wins, never
  blocks. The follower turns targets into GRBL jogs (`$J=G53 G90 G21 Z.. F..`):
  a target further along the current direction is appended (GRBL's planner
  blends collinear blocks, so a sweep fed with z(t) every frame moves smoothly
  with up to `MAX_QUEUED_JOGS` blocks in flight); a reversal or a shorter target
  sends jog-cancel 0x85 (GRBL decelerates, flushes the jog blocks, returns to
  Idle without an alarm and keeps its position), then jogs to the new target.
  Jogs were chosen over G1 because a queued G1 can only be dropped by a reset,
  while 0x85 is GRBL's documented way to retarget, and an out-of-travel jog is
  refused with error:15 instead of a soft-limit alarm. Errors from the follower
  are raised by the next call.

Stopping: `feed_hold()` is `!` (resumable with `resume()`); `hold()`/`stop()` is
`!`, then, once GRBL reports Hold:0 (stopped: a reset now raises no alarm), 0x18
to flush queued motion; position is kept and the guide is Idle and ready.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from rig.clock import Clock
from rig.devices import DeviceError, DeviceTimeout, GuideState, LimitError
from rig.guide import codec
from rig.guide.codec import (
    Alarm,
    Banner,
    Error,
    Event,
    Feedback,
    GrblParser,
    Message,
    Ok,
    Setting,
    Status,
    Unknown,
)
from rig.guide.errors import GrblAlarm, GrblError, GrblReset
from rig.transport import Transport, TransportError, TransportTimeout

MAX_QUEUED_JOGS = 4  # blocks the follower keeps in GRBL's 15-block planner
EPS_MM = 0.002  # GRBL reports 3 decimals


@dataclass
class _Pending:
    line: str
    reply: Event | None = None
    failed: Exception | None = None
    status_seq: int = 0  # reports received before the reply: later ones postdate it


@dataclass
class _Follow:
    target: float | None = None  # machine Z
    feed: float = 0.0  # mm/min
    queued: list[float] = field(default_factory=list)  # acknowledged jog targets
    direction: float = 0.0
    ack_seq: int = -1  # status seq at the last jog's ok
    cancelling: bool = False
    cancel_seq: int = 0


class GrblGuide:
    def __init__(
        self,
        transport: Transport,
        *,
        travel_mm: float,
        speed_mm_s: float,
        clock: Clock,
        home_on_connect: bool = False,
        boot_s: float = 2.5,
        reset_wait_s: float = 1.0,
        command_timeout_s: float = 2.0,
        poll_hz: float = 5.0,
        z_offset_mm: float | None = None,
    ) -> None:
        if not 0.1 <= poll_hz <= 10.0:
            raise ValueError(f"poll_hz {poll_hz} outside 0.1..10 (GRBL advises ≤ 5 Hz)")
        self.url = transport.url
        self.travel_mm = float(travel_mm)
        self.speed_mm_s = float(speed_mm_s)
        self.home_on_connect = home_on_connect
        self.version = ""
        self.settings: dict[int, float] = {}
        self.garbage_lines = 0  # lines the parser could not make sense of
        self._t = transport
        self._clock = clock
        self._boot_s = boot_s
        self._reset_wait_s = reset_wait_s
        self._cmd_timeout = command_timeout_s
        self._poll_period = 1.0 / poll_hz
        self._z_offset_arg = z_offset_mm
        self._z_offset = 0.0 if z_offset_mm is None else z_offset_mm
        self._parser = GrblParser()
        self._cv = threading.Condition()
        self._cmd_lock = threading.Lock()
        # Held by the follower for a whole step, and by whoever clears its target, so a
        # stop can never be overtaken by a jog the follower was just about to send.
        self._motion_lock = threading.Lock()
        self._write_lock = threading.Lock()
        # --- guarded by _cv -------------------------------------------------------------------
        self._status: Status | None = None
        self._status_t = 0.0
        self._status_seq = 0
        self._banner_seq = 0
        self._alarm: Alarm | None = None
        self._critical = False  # "[MSG:Reset to continue]": only 0x18 is served
        self._locked = False  # "[MSG:'$H'|'$X' to unlock]"
        self._pending: _Pending | None = None
        self._unsynced = False  # a reply may still be in flight from a timed-out line
        self._gc_outstanding = 0  # "$G" resync probes sent, not yet answered
        self._after_gc = False
        self._collect: dict[int, float] | None = None
        self._link_error: TransportError | None = None
        self._async_error: DeviceError | None = None
        self._follow = _Follow()
        self._line_moves = False  # G1 moves sent since the last confirmed idle
        self._held = False  # feed_hold() without resume()
        self.messages: deque[str] = deque(maxlen=32)
        self._last_query = -math.inf
        self._closed = False
        self._reader: threading.Thread | None = None
        self._control: threading.Thread | None = None
        self.on_close: list[Callable[[], None]] = []  # run after the link is closed

    # --- lifecycle ---------------------------------------------------------------------------

    def connect(self, *, settings_only: bool = False) -> GrblGuide:
        """Wait for the banner (resetting GRBL if it does not come), read `$$`, check
        the travel, then home or unlock as configured. On failure the link is closed.
        `settings_only` stops after `$$` (no check, no homing, no unlock): for
        `rig guide setup`, which must reach a board whose settings are still wrong."""
        self._reader = threading.Thread(target=self._read_loop, name=f"grbl-rx {self.url}")
        self._reader.daemon = True
        self._reader.start()
        try:
            self._connect(settings_only)
        except BaseException:
            self._shutdown()
            raise
        return self

    def _connect(self, settings_only: bool) -> None:
        self._await_banner()
        self.settings = self.read_settings()
        if settings_only:
            self.request_status()
            return
        s = self.settings
        if self._z_offset_arg is None:
            self._z_offset = s.get(132, 0.0) if s.get(22, 0.0) else 0.0
        if s.get(20, 0.0) and s.get(132, math.inf) + 1e-6 < self.travel_mm:
            raise DeviceError(
                f"guide {self.url}: GRBL's Z travel $132={s[132]:g} mm is shorter than the "
                f"configured travel {self.travel_mm:g} mm; fix guide.travel_mm, or write "
                "the config's settings with `rig guide setup --config FILE`"
            )
        st = self.request_status()
        if self.home_on_connect:
            self.home()
        elif st.state == "Alarm" or self._locked:
            self.unlock()
        self.request_status()
        self._control = threading.Thread(target=self._control_loop, name=f"grbl-ctl {self.url}")
        self._control.daemon = True
        self._control.start()

    def close(self) -> None:
        """Holds first (feed hold, then a reset that flushes queued motion), then
        stops the threads and closes the link. Never hangs. Raises DeviceError if the
        hold could not be confirmed on a link that was still up (the carriage may
        still be moving); a link already lost was reported by the call that saw it,
        and an alarm has halted motion already, so neither raises here."""
        if self._closed:
            return
        failure: DeviceError | None = None
        if self._link_error is None:
            try:
                self.hold()
            except GrblAlarm:
                pass  # GRBL halts all motion in an alarm
            except DeviceError as e:
                failure = e
        self._shutdown()
        if failure is not None:
            why = str(failure).removeprefix(f"guide {self.url}: ")
            raise DeviceError(
                f"guide {self.url}: could not confirm the hold on close ({why}); "
                "the carriage may still be moving"
            ) from failure

    def _shutdown(self) -> None:
        self._closed = True
        with self._cv:
            self._cv.notify_all()
        for th in (self._control, self._reader):
            if th is not None and th is not threading.current_thread():
                th.join(timeout=2)
        self._t.close()
        for fn in self.on_close:
            with contextlib.suppress(Exception):
                fn()

    def __enter__(self) -> GrblGuide:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- LinearGuide -------------------------------------------------------------------------

    def state(self) -> GuideState:
        with self._cv:
            st, t = self._status, self._status_t
            if self._link_error is not None:
                # Stamped with the last report, not now: a dead link's state ages, and
                # the sweep's health step notices it within its limit.
                z = st.z + self._z_offset if st is not None and st.z is not None else math.nan
                return GuideState(
                    t=t if st is not None else -math.inf, z_mm=z, status="Disconnected"
                )
            if st is None or st.z is None:
                return GuideState(t=self._clock.now(), z_mm=math.nan, status="Unknown")
            status = "Alarm" if self._critical else st.state
            return GuideState(t=t, z_mm=st.z + self._z_offset, status=status)

    def move_to(self, z_mm: float, speed_mm_s: float | None = None) -> None:
        """Latest-wins continuous move (jogs, see the module docstring); returns at once."""
        feed = self._check(z_mm, speed_mm_s)
        self._raise_pending_errors()
        with self._cv:
            f = self._follow
            f.target = z_mm - self._z_offset
            f.feed = feed
            self._cv.notify_all()

    def wait_idle(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self._raise_pending_errors()
            left = deadline - time.monotonic()
            with self._cv:
                f = self._follow
                following = f.target is not None or bool(f.queued) or f.cancelling
                st = self._status
            if left <= 0:
                z = self.state().z_mm
                raise DeviceTimeout(
                    f"guide {self.url}: not idle after {timeout_s:g} s "
                    f"(state {st.state if st else 'unknown'}, z={z:.3f} mm)"
                )
            if following:
                with self._cv:
                    self._cv.wait(min(left, 0.05))
                continue
            if not self._held and st is not None and st.state == "Hold":
                st = self.request_status(timeout_s=max(0.0, left))  # maybe resumed since
            if self._held or (st is not None and st.state == "Hold"):
                # G4 would wait for the held motion forever; say so instead.
                raise DeviceError(f"guide {self.url}: in feed hold; resume() or hold() first")
            if self._line_moves:
                # ok to G4 = the planner has run dry (interface.md: `ok` alone is "queued").
                try:
                    self._command(codec.dwell_line(0.01), timeout_s=left)
                except GrblError as e:
                    if e.code != 9:  # 9 = locked out in Jog: still jogging, poll on
                        raise
                    with self._cv:
                        self._cv.wait(min(left, self._poll_period))
                    continue
                self._line_moves = False
            st = self.request_status(timeout_s=max(0.0, deadline - time.monotonic()))
            if st.state == "Idle":
                return
            if st.state == "Hold":
                raise DeviceError(f"guide {self.url}: in feed hold; resume() or hold() first")
            if st.state == "Alarm":
                raise GrblAlarm(self.url, self._alarm.code if self._alarm else None)
            with self._cv:
                self._cv.wait(min(max(0.0, deadline - time.monotonic()), 0.05))

    def hold(self) -> None:
        """Stop motion now and keep position (feed hold, then a reset to flush)."""
        self.stop()

    # --- more than the interface -------------------------------------------------------------

    def line_to(self, z_mm: float, speed_mm_s: float | None = None) -> None:
        """One absolute G1 move, queued behind earlier ones; returns once GRBL has
        queued it (`ok`)."""
        feed = self._check(z_mm, speed_mm_s)
        self._raise_pending_errors()
        self._settle_follow()
        self._command(codec.move_line(z_mm - self._z_offset, feed))
        self._line_moves = True

    def feed_hold(self) -> None:
        """`!`: decelerate and pause (a jog is cancelled instead); `resume()` continues."""
        with self._motion_lock, self._cv:
            self._follow.target = None
        self._held = True
        self._write(codec.FEED_HOLD)

    def resume(self) -> None:
        self._held = False
        self._write(codec.CYCLE_START)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Feed hold, wait until stopped, then soft reset to drop queued motion.
        A reset while still decelerating would raise ALARM:3, hence the wait."""
        with self._motion_lock, self._cv:
            self._follow = _Follow()
            if self._link_error is not None:
                raise self._link_error
            if self._critical:
                return  # already halted, only a reset is served
        try:
            st = self.request_status(timeout_s=min(timeout_s, 1.0))
        except DeviceTimeout:
            # No report: homing (GRBL ignores `?` then) or a wedged board. A feed hold
            # does not stop homing; a reset does (ALARM:6) and is the last resort.
            self._write(codec.FEED_HOLD)
            self.reset()
            return
        if st.state == "Alarm":
            return
        if st.state == "Idle" and not self._line_moves:
            return  # nothing moving or queued: no reset needed
        self._write(codec.FEED_HOLD)
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.request_status(timeout_s=max(0.05, deadline - time.monotonic()))
            if st.state == "Idle" or (st.state == "Hold" and st.substate == 0):
                break
            if st.state == "Alarm":
                return
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"guide {self.url}: did not stop within {timeout_s:g} s")
        if st.state == "Hold":
            self.reset()
        self._line_moves = False
        self._held = False

    def reset(self) -> None:
        """Soft reset (0x18) and wait for the banner. Stops at once; in motion GRBL
        raises ALARM:3 (position may be lost), otherwise position is kept."""
        with self._cv:
            seq = self._banner_seq
        self._write(codec.SOFT_RESET)
        if not self._wait_banner(seq, self._reset_wait_s + 1.0):
            raise DeviceTimeout(f"guide {self.url}: no banner after a soft reset")
        with contextlib.suppress(DeviceError):
            self.request_status(timeout_s=1.0)  # so state() does not show the pre-reset report

    def unlock(self) -> None:
        """`$X`: leave the alarm lock without homing (GRBL then trusts its counter)."""
        self._command("$X")
        with self._cv:
            self._locked = False
            self._alarm = None

    def home(self, timeout_s: float | None = None) -> None:
        """`$H`; its `ok` arrives when the cycle has finished."""
        self._settle_follow()
        if timeout_s is None:
            s = self.settings
            seek = max(s.get(25, 500.0), 1.0) / 60.0
            locate = max(s.get(24, 25.0), 1.0) / 60.0
            pull = s.get(27, 1.0)
            timeout_s = 1.5 * s.get(132, self.travel_mm) / seek + 3 * pull / locate + 10.0
        self._command("$H", timeout_s=timeout_s)
        with self._cv:
            self._locked = False
            self._alarm = None
        self._line_moves = False
        with contextlib.suppress(DeviceError):
            self.request_status()  # state() then shows the homed position, not the old one

    def command(self, line: str, timeout_s: float | None = None) -> None:
        """Send one raw line and wait for its `ok` (GrblError on `error:N`)."""
        self._command(line, timeout_s)

    def read_settings(self) -> dict[int, float]:
        with self._cv:
            self._collect = {}
        try:
            self._command("$$")
            with self._cv:
                return dict(self._collect)
        finally:
            with self._cv:
                self._collect = None

    def request_status(self, timeout_s: float = 1.0) -> Status:
        """A status report generated after this call."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            seq = self._status_seq
        while True:
            # On demand (a wait, a stop) at most every 50 ms; GRBL ignores a `?` that
            # arrives before the previous report went out, so this cannot pile up.
            self._query(min_gap_s=0.05)
            with self._cv:
                got = self._cv.wait_for(
                    lambda: self._status_seq > seq or self._link_error is not None or self._closed,
                    # Short slices: if our `?` was skipped (one just went out and its
                    # report is already in), the next pass sends a new one.
                    timeout=max(0.0, min(deadline - time.monotonic(), 0.06)),
                )
                if self._link_error is not None:
                    raise self._link_error
                if self._closed:
                    raise DeviceError(f"guide {self.url}: closed")
                if got and self._status is not None and self._status_seq > seq:
                    return self._status
                if self._critical:
                    raise GrblAlarm(self.url, self._alarm.code if self._alarm else None)
            if time.monotonic() >= deadline:
                raise DeviceTimeout(f"guide {self.url}: no status report within {timeout_s:g} s")

    # --- internals: checks -------------------------------------------------------------------

    def _check(self, z_mm: float, speed_mm_s: float | None) -> float:
        if not math.isfinite(z_mm) or not 0.0 <= z_mm <= self.travel_mm:
            raise LimitError(
                f"guide {self.url}: z={z_mm} mm is outside 0..{self.travel_mm:g} mm; not sent"
            )
        speed = self.speed_mm_s if speed_mm_s is None else speed_mm_s
        if not math.isfinite(speed) or speed <= 0:
            raise LimitError(f"guide {self.url}: speed {speed} mm/s must be positive; not sent")
        return speed * 60.0

    def _raise_pending_errors(self) -> None:
        with self._cv:
            if self._link_error is not None:
                raise self._link_error
            err, self._async_error = self._async_error, None
            if err is not None:
                raise err
            if self._critical or (self._alarm is not None and self._locked):
                raise GrblAlarm(self.url, self._alarm.code if self._alarm else None)
            if self._locked:
                raise GrblAlarm(self.url, None)

    # --- internals: I/O ----------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        with self._write_lock:
            try:
                self._t.write(data)
            except TransportError as e:
                self._lost(e)
                assert self._link_error is not None
                raise self._link_error from e

    def _query(self, min_gap_s: float) -> None:
        now = time.monotonic()
        if now - self._last_query >= min_gap_s:
            self._last_query = now
            self._write(codec.STATUS_QUERY)

    def _command(self, line: str, timeout_s: float | None = None) -> _Pending:
        data = codec.encode_line(line)
        timeout = self._cmd_timeout if timeout_s is None else timeout_s
        with self._cmd_lock:
            with self._cv:
                if self._link_error is not None:
                    raise self._link_error
                if self._critical:
                    raise GrblAlarm(
                        self.url, self._alarm.code if self._alarm else None, f"(not sent: {line!r})"
                    )
                unsynced = self._unsynced
            if unsynced:
                self._resync()
            p = _Pending(line)
            with self._cv:
                self._pending = p
            try:
                self._write(data)
                with self._cv:
                    self._cv.wait_for(
                        lambda: (
                            p.reply is not None
                            or p.failed is not None
                            or self._link_error is not None
                        ),
                        timeout=timeout,
                    )
            finally:
                with self._cv:
                    self._pending = None
                    if p.reply is None and p.failed is None:
                        self._unsynced = True  # its reply may still come: resync first
        if p.failed is not None:
            raise p.failed
        if self._link_error is not None and p.reply is None:
            raise self._link_error
        if p.reply is None:
            raise DeviceTimeout(f"guide {self.url}: no reply to {line!r} within {timeout:g} s")
        if isinstance(p.reply, Error):
            raise GrblError(self.url, p.reply.code, line)
        return p

    def _resync(self) -> None:
        """After a timed-out line, find the reply stream's edge again without a reset:
        `$G` answers `[GC:...]` then `ok` in any state, so every `ok`/`error` before
        that `[GC:` belonged to older lines and is dropped."""
        with self._cv:
            self._gc_outstanding += 1
        self._write(b"$G\n")
        with self._cv:
            if not self._cv.wait_for(
                lambda: not self._unsynced or self._link_error is not None,
                timeout=self._cmd_timeout,
            ):
                raise DeviceTimeout(f"guide {self.url}: lost sync with GRBL (no reply to '$G')")
            if self._link_error is not None:
                raise self._link_error

    def _lost(self, e: TransportError) -> None:
        with self._cv:
            if self._link_error is None:
                self._link_error = TransportError(f"guide {self.url}: link lost: {e}")
            if self._pending is not None and self._pending.failed is None:
                self._pending.failed = self._link_error
            self._cv.notify_all()

    # --- internals: connect ------------------------------------------------------------------

    def _await_banner(self) -> None:
        # The UNO resets when the port opens and prints its banner ~1-2 s later.
        # No banner (no auto-reset, or it was flushed on open): soft-reset, twice.
        seq = 0  # the reader runs already: a banner may have arrived by now
        if not self._wait_banner(seq, self._boot_s):
            for _ in range(2):
                self._write(codec.SOFT_RESET)
                if self._wait_banner(seq, self._reset_wait_s):
                    break
            else:
                raise DeviceTimeout(
                    f"guide {self.url}: no GRBL banner (\"Grbl 1.1x ['$' for help]\") after "
                    f"opening and two soft resets; is this a GRBL 1.1 board at 115200 baud? "
                    f"({self.garbage_lines} unreadable lines received)"
                )
        if not self.version.startswith("1.1"):
            raise DeviceError(
                f"guide {self.url}: speaks GRBL {self.version}; rig.guide needs GRBL 1.1"
            )
        # Pushed messages right after the banner (the unlock reminder) are handled
        # by the reader; nothing to flush because nothing was sent yet.

    def _wait_banner(self, seq: int, timeout_s: float) -> bool:
        with self._cv:
            self._cv.wait_for(
                lambda: self._banner_seq > seq or self._link_error is not None, timeout=timeout_s
            )
            if self._link_error is not None:
                raise self._link_error
            return self._banner_seq > seq

    # --- internals: the reader thread --------------------------------------------------------

    def _read_loop(self) -> None:
        while not self._closed:
            try:
                data = self._t.read(4096, 0.05)
            except TransportTimeout:
                continue
            except TransportError as e:
                if not self._closed:
                    self._lost(e)
                return
            events = self._parser.feed(data)
            if events:
                with self._cv:
                    for ev in events:
                        self._handle(ev)
                    self._cv.notify_all()

    def _handle(self, ev: Event) -> None:  # called with _cv held
        if isinstance(ev, Ok | Error):
            if self._after_gc:
                self._after_gc = False
                self._gc_outstanding = max(0, self._gc_outstanding - 1)
                if self._gc_outstanding == 0:
                    self._unsynced = False
                return
            if self._unsynced:
                return  # a late reply to a line that timed out
            p = self._pending
            if p is not None and p.reply is None and p.failed is None:
                p.reply = ev
                p.status_seq = self._status_seq
            return
        if isinstance(ev, Status):
            self._status = ev
            self._status_t = self._clock.now()
            self._status_seq += 1
            return
        if isinstance(ev, Alarm):
            self._alarm = ev
            self._locked = True
            self._follow = _Follow()
            p = self._pending
            if p is not None and p.reply is None and p.failed is None:
                p.failed = GrblAlarm(self.url, ev.code, f"while waiting for {p.line!r}")
                self._unsynced = True
            elif self._async_error is None:
                self._async_error = GrblAlarm(self.url, ev.code)
            return
        if isinstance(ev, Banner):
            self.version = ev.version
            self._banner_seq += 1
            self._critical = False
            self._locked = False  # re-set by the unlock reminder that follows, if locked
            self._unsynced = False
            self._gc_outstanding = 0
            self._after_gc = False
            self._follow = _Follow()
            p = self._pending
            if p is not None and p.reply is None and p.failed is None:
                p.failed = GrblReset(f"guide {self.url}: GRBL reset while waiting for {p.line!r}")
            return
        if isinstance(ev, Message):
            self.messages.append(ev.text)
            if ev.text == "Reset to continue":
                self._critical = True
            elif "to unlock" in ev.text:
                self._locked = True
            elif ev.text.startswith("Caution: Unlocked"):
                self._locked = False
                self._alarm = None
            return
        if isinstance(ev, Feedback):
            if ev.kind == "GC" and self._gc_outstanding > 0:
                self._after_gc = True
            return
        if isinstance(ev, Setting):
            if self._collect is not None:
                self._collect[ev.number] = ev.value
            return
        if isinstance(ev, Unknown):
            self.garbage_lines += 1

    # --- internals: the control thread (status poll + follower) ------------------------------

    def _control_loop(self) -> None:
        while not self._closed:
            try:
                self._query(min_gap_s=self._poll_period)
                with self._motion_lock:
                    self._follow_step()
            except DeviceError as e:
                with self._cv:
                    if self._link_error is not None:
                        return
                    self._async_error = e
                    self._follow = _Follow()
            with self._cv:
                self._cv.wait(0.02)

    def _settle_follow(self) -> None:
        """Before a G-code line or $H: end any jog (G-code is locked out while jogging)."""
        with self._motion_lock, self._cv:
            f = self._follow
            active = f.target is not None or bool(f.queued) or f.cancelling
            f.target = None
            st = self._status
        if active or (st is not None and st.state == "Jog"):
            self._write(codec.JOG_CANCEL)
            deadline = time.monotonic() + 10.0
            while self.request_status(timeout_s=2.0).state == "Jog":
                if time.monotonic() > deadline:
                    raise DeviceTimeout(f"guide {self.url}: jog did not cancel")
            with self._cv:
                self._follow = _Follow()

    def _follow_step(self) -> None:
        with self._cv:
            f = self._follow
            st, seq = self._status, self._status_seq
            if f.target is None and not f.cancelling:
                return
            if st is None or st.z is None or self._critical or self._locked:
                return
        pos = st.z
        if f.cancelling:
            if seq > f.cancel_seq and st.state == "Idle":
                f.cancelling = False
                f.queued.clear()
            else:
                return
        if f.target is None:
            return
        target, feed = f.target, f.feed
        if st.state == "Idle" and seq > f.ack_seq:
            f.queued.clear()  # a report newer than the last jog's ok says it is all done
        if not f.queued:
            if st.state != "Idle" or seq <= f.ack_seq:
                return  # a line move, a hold or homing owns the machine, or the report is stale
            if abs(target - pos) <= EPS_MM:
                with self._cv:
                    if f.target == target:
                        f.target = None  # reached
                return
            f.direction = 1.0 if target > pos else -1.0
            self._jog(f, target, feed)
            return
        last = f.queued[-1]
        f.queued = [q for q in f.queued[:-1] if (q - pos) * f.direction > EPS_MM] + [last]
        if abs(target - last) <= EPS_MM:
            return
        if (target - last) * f.direction > 0:
            if len(f.queued) < MAX_QUEUED_JOGS:
                self._jog(f, target, feed)
            return
        # Reversal or a nearer target: cancel, let it stop, jog again from there.
        self._write(codec.JOG_CANCEL)
        with self._cv:
            f.cancelling = True
            f.cancel_seq = self._status_seq

    def _jog(self, f: _Follow, target: float, feed: float) -> None:
        try:
            p = self._command(codec.jog_line(target, feed))
        except GrblError:
            with self._cv:
                f.target = None
            raise
        with self._cv:
            f.queued.append(target)
            f.ack_seq = p.status_seq
