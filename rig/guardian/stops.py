"""The guardian's safe-stop steps, each through the project's own codecs and
sessions (no driver threads: one conversation, then close).

Each step retries until it is confirmed or `deadline` passes: the link may be
busy for a moment while the dead process's file descriptors are released (a
serial port it held locked, a robot that serves one TCP client at a time)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from rig.devices import DeviceError
from rig.guardian.spec import LightsSpec, RobotSpec
from rig.transport import Transport, TransportError, TransportTimeout, open_transport
from rig.transport.url import redact

RETRY_S = 0.02  # between attempts: the port is usually free within milliseconds
STOP_TRIES = 3  # stop requests on one link before it is reopened


def _connect_timeout(url: str) -> float:
    # an SSH handshake and login over Wi-Fi takes longer than a local port or socket
    return 5.0 if url.startswith("ssh://") else 1.0


@dataclass(frozen=True)
class Outcome:
    device: str  # "robot epuck", "guide", "lights"
    step: str  # "stop", "hold", "off"
    ok: bool
    message: str
    attempts: int


def _retry(device: str, step: str, deadline: float, attempt: Callable[[], str]) -> Outcome:
    n = 0
    last = ""
    while True:
        n += 1
        try:
            return Outcome(device, step, True, attempt(), n)
        except (TransportError, DeviceError, OSError, ValueError) as e:
            last = f"{type(e).__name__}: {e}"
        if time.monotonic() + RETRY_S > deadline:
            return Outcome(device, step, False, last, n)
        time.sleep(RETRY_S)


def stop_robot(robot: RobotSpec, deadline: float) -> Outcome:
    """Open the robot's link afresh and send its protocol's confirmed stop (e-puck2:
    speeds 0,0 echoed or acknowledged; Khepera IV: `D,0,0` answered, then `L,0,0`
    to idle the motors, as its driver's close does)."""

    def attempt() -> str:
        session = _robot_session(robot)
        try:
            # A command run over SSH (kh4server) may still be starting: ask again on
            # the same link rather than open a new one
            for tries_left in range(STOP_TRIES - 1, -1, -1):
                try:
                    session.send_stop()
                    break
                except DeviceError:
                    if tries_left == 0 or time.monotonic() > deadline:
                        raise
        finally:
            with contextlib.suppress(Exception):
                session.close()
        return f"stop confirmed on {redact(robot.url)}"

    return _retry(f"robot {robot.name}", "stop", deadline, attempt)


def _robot_session(robot: RobotSpec) -> _StopSession:
    if robot.kind == "epuck2":
        from rig.robots.epuck2.driver import open_epuck2_transport, session_for

        return session_for(robot.url, open_epuck2_transport(robot.url, _connect_timeout(robot.url)))
    if robot.kind == "khepera4":
        from rig.robots.khepera4.session import Kh4Session

        return Kh4Session(open_transport(robot.url, _connect_timeout(robot.url)))
    raise ValueError(f"robot {robot.name!r}: unknown kind {robot.kind!r}")


class _StopSession(Protocol):
    """The part of rig.robots.link.DeviceSession the guardian uses."""

    def send_stop(self) -> None: ...

    def close(self) -> None: ...


def hold_guide(url: str, deadline: float) -> Outcome:
    """GRBL feed hold (`!`, a real-time byte served in any state; a jog is cancelled),
    confirmed by a status report in Hold, Idle or Alarm (all of which are not moving).
    A real UNO resets when its port opens: that, too, halts motion."""
    from rig.guide import codec

    def attempt() -> str:
        t = open_transport(url, _connect_timeout(url))
        try:
            t.write(codec.FEED_HOLD)
            state = _status_after(t, min(deadline, time.monotonic() + 2.0))
        finally:
            t.close()
        if state not in ("Hold", "Idle", "Alarm", "Door", "Sleep"):
            raise DeviceError(f"guide {url}: status {state} after the feed hold")
        return f"feed hold confirmed ({state}) on {url}"

    return _retry("guide", "hold", deadline, attempt)


def _status_after(t: Transport, until: float) -> str:
    from rig.guide.codec import FEED_HOLD, STATUS_QUERY, GrblParser, Status

    parser = GrblParser()
    next_query = 0.0
    while True:
        now = time.monotonic()
        if now >= until:
            raise DeviceError("no status report after the feed hold")
        if now >= next_query:
            # After a reset (port opened on a real UNO) the hold byte was lost: resend.
            t.write(FEED_HOLD + STATUS_QUERY)
            next_query = now + 0.1
        with contextlib.suppress(TransportTimeout):
            for ev in parser.feed(t.read(4096, 0.05)):
                if isinstance(ev, Status):
                    return ev.state


def lights_off(spec: LightsSpec, deadline: float) -> Outcome:
    from rig.config import LightsConfig
    from rig.devices import Light
    from rig.lighting import open_lights

    def attempt() -> str:
        lights = open_lights(LightsConfig(spec.url, spec.white_port, spec.uv_port))
        try:
            lights.set(Light.OFF)
        finally:
            lights.close()
        return f"off on {spec.url}"

    return _retry("lights", "off", deadline, attempt)
