"""The threaded side of a real robot driver, shared by the e-puck2 and the Khepera IV.

Concurrency model (one for every robot driver): the protocol conversation runs on
one plain background thread per robot and never on the caller's. The caller's
`set_wheel_speeds()` only stores the latest command and wakes the thread
(latest wins); `state()` returns the newest snapshot the thread made, stamped
with the injected clock. So a Wi-Fi stall of seconds delays the robot, never the
capture loop.

The thread owns the dead-man: a moving command older than `deadman_s` is
replaced by a stop. `close()` always ends with a confirmed stop, or raises.

A `DeviceSession` is the protocol-specific part: it speaks one wire protocol over
one Transport and is only ever called from one thread at a time.

Timing uses the Clock for stamps and dead-man decisions and threading.Event for
waiting (so close() can wake the thread at once). Real drivers need a clock that
moves with wall time, i.e. SystemClock.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, TypeVar

if TYPE_CHECKING:
    from rig.config import RobotConfig

from rig.clock import Clock
from rig.devices import DeviceError, DeviceTimeout, LimitError, RobotState
from rig.robots.deadman import DeadMan, WrapCounter
from rig.transport import TransportError, TransportTimeout


@dataclass(frozen=True)
class Reading:
    """What one exchange with the robot returned, in native units."""

    left_count: int  # odometry counter as the robot reports it (it may wrap)
    right_count: int
    proximity: tuple[int, ...] | None = None
    battery_v: float | None = None


class DeviceSession(Protocol):
    url: str

    def handshake(self) -> Reading:
        """Connect-time conversation (banner, version, first reading). Raises
        DeviceTimeout if the robot does not answer, DeviceError if it is not one."""
        ...

    def exchange(self, left: int, right: int) -> Reading | None:
        """Make (left, right) the robot's speed and poll it. None: no reply yet
        (a stall the link tolerates up to its stall timeout). Raises TransportError
        when the link is gone, ProtocolError on bytes it cannot parse."""
        ...

    def send_stop(self) -> None:
        """Stop the robot now and confirm it; raise if that cannot be confirmed."""
        ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Snapshot:
    t: float
    left_count: int  # wrap-free, relative to the first reading
    right_count: int
    sent: tuple[int, int]  # native speeds the robot was last given
    proximity: tuple[int, ...] | None
    battery_v: float | None


@dataclass(frozen=True)
class LinkStats:
    exchanges: int
    stalls: int
    protocol_errors: int
    deadman_stops: tuple[float, ...]  # clock times the dead-man replaced a command by a stop
    round_trips_s: tuple[float, ...]  # recent exchange durations that produced a reading


class RobotLink:
    def __init__(
        self,
        name: str,
        session: DeviceSession,
        clock: Clock,
        deadman_s: float = 0.5,
        period_s: float = 0.02,
        counter_bits: int = 16,
        stall_timeout_s: float = 5.0,
        max_protocol_errors: int = 5,
    ) -> None:
        self.name = name
        self.url = session.url
        self._session = session
        self._clock = clock
        self._deadman = DeadMan(deadman_s)
        self._period_s = period_s
        self._stall_timeout_s = stall_timeout_s
        self._max_protocol_errors = max_protocol_errors
        self._odo = (WrapCounter(counter_bits), WrapCounter(counter_bits))
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._cmd = (0, 0)
        self._sent = (0, 0)
        self._snapshot: Snapshot | None = None
        self._error: DeviceError | None = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._exchanges = 0
        self._stalls = 0
        self._protocol_errors = 0
        self._deadman_stops: list[float] = []
        self._rtts: deque[float] = deque(maxlen=4096)

    def _fail(self, what: str, cause: BaseException | None = None) -> DeviceError:
        cls = DeviceTimeout if isinstance(cause, DeviceTimeout) else DeviceError
        # Transport messages start with the URL; it is in our prefix already.
        what = what.replace(f"{self.url}: ", "")
        return cls(f"robot {self.name!r} ({self.url}): {what}")

    # --- caller side ---------------------------------------------------------------------

    def start(self) -> None:
        """Handshake on the caller's thread (so "does not answer" surfaces at open),
        then hand the conversation to the background thread."""
        try:
            first = self._session.handshake()
        except (TransportError, DeviceError) as e:
            self._session.close()
            raise self._fail(str(e), e) from e
        self._store(first)
        self._thread = threading.Thread(
            target=self._run, name=f"rig-robot-{self.name}", daemon=True
        )
        self._thread.start()
        # A forgotten close() must still stop the robot when the program exits.
        atexit.register(self._atexit)

    def command(self, left: int, right: int) -> None:
        self._raise_if_failed()
        now = self._clock.now()
        with self._lock:
            self._cmd = (left, right)
            if (left, right) == (0, 0):
                self._deadman.disarm()
            else:
                self._deadman.refresh(now)
        self._wake.set()

    def snapshot(self) -> Snapshot:
        self._raise_if_failed()
        with self._lock:
            snap = self._snapshot
        assert snap is not None  # start() stored the handshake reading
        return snap

    def stats(self) -> LinkStats:
        with self._lock:
            return LinkStats(
                exchanges=self._exchanges,
                stalls=self._stalls,
                protocol_errors=self._protocol_errors,
                deadman_stops=tuple(self._deadman_stops),
                round_trips_s=tuple(self._rtts),
            )

    @property
    def failed(self) -> DeviceError | None:
        return self._error

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise self._fail("already closed")

    def close(self) -> None:
        """Stop the thread, then stop the robot and confirm it, then close the link.
        Raises DeviceError if the stop could not be confirmed: the robot may still be
        moving and whoever is next to it must know."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self._atexit)
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=self._stall_timeout_s + 2.0)
        stop_error: BaseException | None = None
        try:
            # If the thread is still stuck in an exchange, sending anyway is the lesser
            # evil: a stop interleaved with a poll beats a robot driving off the table.
            self._session.send_stop()
            with self._lock:
                self._sent = (0, 0)
        except (TransportError, DeviceError) as e:
            stop_error = e
        finally:
            self._session.close()
        if stop_error is not None:
            prior = f" after: {self._error}" if self._error is not None else ""
            raise self._fail(f"could not confirm the stop on close: {stop_error}{prior}") from (
                stop_error
            )

    def _atexit(self) -> None:
        with contextlib.suppress(DeviceError):
            self.close()

    # --- thread side ---------------------------------------------------------------------

    def _store(self, r: Reading) -> None:
        left = self._odo[0].update(r.left_count)
        right = self._odo[1].update(r.right_count)
        now = self._clock.now()
        with self._lock:
            prev = self._snapshot
            # Sensors polled less often than odometry keep their last value.
            prox = r.proximity if r.proximity is not None or prev is None else prev.proximity
            volts = r.battery_v if r.battery_v is not None or prev is None else prev.battery_v
            self._snapshot = Snapshot(
                t=now,
                left_count=left,
                right_count=right,
                sent=self._sent,
                proximity=prox,
                battery_v=volts,
            )

    def _run(self) -> None:
        last_reading = time.monotonic()
        consecutive_protocol_errors = 0
        while not self._stopping.is_set():
            cycle_start = time.monotonic()
            now = self._clock.now()
            with self._lock:
                if self._deadman.expired(now):
                    self._cmd = (0, 0)
                    self._deadman.disarm()
                    self._deadman_stops.append(now)
                cmd = self._cmd
            try:
                t0 = time.perf_counter()
                reading = self._session.exchange(*cmd)
                rtt = time.perf_counter() - t0
            except TransportTimeout:
                reading = None
            except TransportError as e:
                self._give_up(self._fail(f"link lost: {e}", e))
                return
            except DeviceError as e:  # ProtocolError and friends: garbage on the line
                consecutive_protocol_errors += 1
                with self._lock:
                    self._protocol_errors += 1
                if consecutive_protocol_errors >= self._max_protocol_errors:
                    self._give_up(
                        self._fail(f"{consecutive_protocol_errors} bad replies in a row: {e}", e)
                    )
                    return
                continue
            except Exception as e:
                # A bug must not leave a robot driving with nobody minding it.
                self._give_up(self._fail(f"driver thread crashed: {e!r}", e))
                return
            with self._lock:
                self._exchanges += 1
                self._sent = cmd
            if reading is None:
                with self._lock:
                    self._stalls += 1
                silent = time.monotonic() - last_reading
                if silent > self._stall_timeout_s:
                    self._give_up(
                        self._fail(
                            f"no reply for {silent:.1f} s (limit {self._stall_timeout_s:g} s)",
                            DeviceTimeout("stall"),
                        )
                    )
                    return
                # Sessions usually waited already; this only stops a session that fails
                # fast from spinning. A new command (a stop!) still wakes us at once.
                if self._wake.wait(self._period_s / 4):
                    self._wake.clear()
                continue
            consecutive_protocol_errors = 0
            last_reading = time.monotonic()
            with self._lock:
                self._rtts.append(rtt)
            self._store(reading)
            rest = self._period_s - (time.monotonic() - cycle_start)
            if rest > 0 and self._wake.wait(rest):
                self._wake.clear()
            else:
                self._wake.clear()

    def _give_up(self, error: DeviceError) -> None:
        self._error = error
        # Best effort: the link may be half alive (a stall, not a cut).
        with contextlib.suppress(TransportError, DeviceError):
            self._session.send_stop()


@dataclass(frozen=True)
class WheelUnits:
    """How a robot's native units map to millimetres."""

    mm_per_count: float  # odometry counter → mm of wheel travel
    mm_s_per_unit: float  # native speed unit → mm/s
    max_units: int  # the largest speed the driver will command


R = TypeVar("R")


def open_configured(cfg: RobotConfig, kind: str, clock: Clock, connect: Callable[..., R]) -> R:
    """Connect a config entry's robot with `connect(name, url, clock, deadman_s=, axle_mm=)`,
    so that every failure names the robot and its URL (password hidden) exactly once."""
    from rig.transport.url import redact

    if cfg.kind != kind:
        raise DeviceError(f"robot {cfg.name!r}: kind is {cfg.kind!r}, not {kind!r}")
    try:
        return connect(cfg.name, cfg.url, clock, deadman_s=cfg.deadman_s, axle_mm=cfg.axle_mm)
    except DeviceError as e:
        msg = str(e)
        if msg.startswith(f"robot {cfg.name!r}"):
            raise
        # Transport errors start with the URL; say which robot it is, once.
        msg = msg.removeprefix(f"{cfg.url}: ")
        raise type(e)(f"robot {cfg.name!r} ({redact(cfg.url)}): {msg}") from e


def to_native(
    units: WheelUnits, robot: str, left_mm_s: float, right_mm_s: float
) -> tuple[int, int]:
    """mm/s → native speed units, or LimitError (nothing sent).

    Policy: speeds beyond ±max (by more than half a unit of rounding) are refused,
    not clamped. Clamping one wheel of a turning robot silently changes its path's
    curvature; the caller can read `max_speed_mm_s` and scale both wheels instead.
    Within that half unit, values are clamped to ±max so rounding never trips it."""
    out = []
    max_mm_s = units.max_units * units.mm_s_per_unit
    for side, v in (("left", left_mm_s), ("right", right_mm_s)):
        if not math.isfinite(v):
            raise LimitError(f"robot {robot!r}: {side} speed {v!r} is not a number")
        n = v / units.mm_s_per_unit
        if abs(n) > units.max_units + 0.5:
            raise LimitError(
                f"robot {robot!r}: {side} speed {v:.1f} mm/s exceeds ±{max_mm_s:.1f} mm/s"
            )
        out.append(max(-units.max_units, min(units.max_units, round(n))))
    return out[0], out[1]


class LinkedRobot:
    """A MobileRobot over a RobotLink; the per-robot classes add their extras."""

    kind: str = ""

    def __init__(self, name: str, link: RobotLink, units: WheelUnits, axle_mm: float) -> None:
        self.name = name
        self.axle_mm = axle_mm
        self.units = units
        self.max_speed_mm_s = units.max_units * units.mm_s_per_unit
        self.link = link

    @property
    def url(self) -> str:
        return self.link.url

    def set_wheel_speeds(self, left_mm_s: float, right_mm_s: float) -> None:
        self.link.command(*to_native(self.units, self.name, left_mm_s, right_mm_s))

    def set_native_speeds(self, left: int, right: int) -> None:
        """Native units (steps/s, or pulses/10 ms); same limits, same dead-man."""
        for side, v in (("left", left), ("right", right)):
            if abs(v) > self.units.max_units:
                raise LimitError(
                    f"robot {self.name!r}: {side} speed {v} exceeds ±{self.units.max_units} "
                    "native units"
                )
        self.link.command(int(left), int(right))

    def stop(self) -> None:
        self.link.command(0, 0)

    def state(self) -> RobotState:
        s = self.link.snapshot()
        u = self.units
        return RobotState(
            t=s.t,
            left_mm=s.left_count * u.mm_per_count,
            right_mm=s.right_count * u.mm_per_count,
            left_mm_s=s.sent[0] * u.mm_s_per_unit,
            right_mm_s=s.sent[1] * u.mm_s_per_unit,
            battery_v=s.battery_v,
        )

    def proximity(self) -> tuple[int, ...] | None:
        return self.link.snapshot().proximity

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> LinkedRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
