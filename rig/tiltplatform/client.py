"""TiltPlatform over the tilt firmware's JSON-lines protocol.

Threads (the capture loop never waits on the network):
- the caller's thread: `set_tilt`/`level` check limits (LimitError), put the
  command in a latest-wins slot and return; `state()` returns the last snapshot.
- a supervisor thread owns the link: connects (and reconnects with backoff),
  writes requests, sends the heartbeat (`get_state` every `heartbeat_s`, which
  also feeds the firmware's watchdog and refreshes the snapshot), and drops a
  link whose heartbeat goes unanswered for `link_timeout_s`.
- a reader thread per link turns lines into replies.
Only the supervisor writes, so a stalled Wi-Fi link blocks nobody else.

The latest command is re-asserted whenever the firmware no longer follows it
through no choice of ours: after a reconnect, or when a heartbeat shows that
the firmware's watchdog tripped during a stall. While this client is alive its
last command is what it wants; the firmware's watchdog protects against a
*dead* client, and levels the dish while the link is down.

Time: snapshots are stamped with the injected Clock (midpoint of the request's
round trip); waiting on sockets is real time, since the network is.
"""

from __future__ import annotations

import hmac
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import Any

from rig.clock import Clock
from rig.devices import DeviceError, DeviceTimeout, LimitError, TiltState
from rig.tiltplatform.protocol import (
    LineSplitter,
    Reply,
    ReplyError,
    decode_reply,
    encode_auth,
    encode_request,
)
from rig.transport import (
    Transport,
    TransportError,
    TransportTimeout,
    check_url,
    open_transport,
    scheme_of,
)

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
PROTOCOL_VERSION = 1
_BUSY_CODES = frozenset({"busy", "calibrating"})


class TiltCommandError(DeviceError):
    """The firmware refused a command; `code` is the protocol's error code."""

    def __init__(self, url: str, cmd: str, code: str, message: str) -> None:
        super().__init__(f"{url}: {cmd} refused ({code}): {message}")
        self.code = code


@dataclass
class _Pending:
    cmd: str
    kind: str  # "user" | "hello" | "auth" | "heartbeat" | "desired"
    sent_at: float
    future: Future[Reply] | None = None
    seq: int = 0  # for "desired": which command this was
    hello: dict[str, Any] | None = None  # for "auth": the hello it completes
    expect: str = ""  # for "auth": the server_mac that proves the firmware's secret


@dataclass
class _Link:
    transport: Transport
    dead: threading.Event = field(default_factory=threading.Event)
    pending: dict[int, _Pending] = field(default_factory=dict)
    reader: threading.Thread | None = None
    heartbeat_inflight: bool = False
    heartbeat_sent_at: float = 0.0
    desired_inflight: bool = False


def open_link(url: str, timeout_s: float) -> Transport:
    if scheme_of(url) == "tcp":
        from rig.transport.tcp import open_tcp

        return open_tcp(url, timeout_s, default_port=DEFAULT_PORT)
    return open_transport(url, timeout_s)


class TiltClient:
    def __init__(
        self,
        url: str,
        clock: Clock,
        *,
        max_tilt_deg: float = 15.0,
        rate_dps: float | None = None,
        heartbeat_s: float = 0.2,
        request_timeout_s: float = 2.0,
        link_timeout_s: float = 2.0,
        connect_timeout_s: float = 3.0,
        give_up_s: float = 10.0,
        busy_grace_s: float = 3.0,
        on_close: Callable[[], object] | None = None,
        secret: bytes | None = None,
    ) -> None:
        self.url = url
        self._secret = secret
        self._clock = clock
        self._config_max_tilt = max_tilt_deg
        self.max_tilt_deg = max_tilt_deg
        self._rate = rate_dps
        self._heartbeat_s = heartbeat_s
        self._request_timeout_s = request_timeout_s
        self._link_timeout_s = link_timeout_s
        self._connect_timeout_s = connect_timeout_s
        self._give_up_s = give_up_s
        self._busy_grace_s = busy_grace_s
        self._on_close = on_close

        self._cond = threading.Condition()
        self._link: _Link | None = None
        self._next_id = 1
        # (id, line, pending, the command seq it must follow)
        self._outbox: list[tuple[int, bytes, _Pending, int]] = []
        # Latest-wins command slot: (cmd, args), its sequence number, and what was acked.
        self._desired: tuple[str, dict[str, float]] | None = None
        self._desired_seq = 0
        self._sent_seq = 0
        self._acked_seq = 0
        self._retry_at = 0.0
        self._busy_since: float | None = None
        self._error: DeviceError | None = None
        self._hello: dict[str, Any] | None = None
        self._raw: dict[str, Any] | None = None
        self._state: TiltState | None = None
        self._down_since: float | None = time.monotonic()
        self._last_heartbeat = 0.0
        self._closing = False
        self._closed = False
        self.reconnects = 0
        self.reasserts = 0
        self._connect_error: str | None = None
        self._link_seen = False  # a connection was accepted at least once
        self._ready = threading.Event()
        self._supervisor: threading.Thread | None = None

    # --- lifecycle -------------------------------------------------------------------------

    def connect(self, timeout_s: float = 5.0) -> TiltClient:
        """Start the link threads; return once the firmware answered hello and a first
        state. Raises DeviceTimeout/DeviceError if it does not within timeout_s; a
        malformed URL raises at once (the link thread would only retry it)."""
        check_url(self.url, default_port=DEFAULT_PORT if scheme_of(self.url) == "tcp" else None)
        if self._supervisor is None:
            self._supervisor = threading.Thread(
                target=self._supervise, name="tilt-link", daemon=True
            )
            self._supervisor.start()
        if not self._ready.wait(timeout_s):
            with self._cond:
                err = self._error
            self.close(level=False)
            if err is not None:
                raise err
            with self._cond:
                last = self._connect_error
            why = f" (last error: {last})" if last else ""
            if not last and self._link_seen:
                why = " (it accepted the connection but sent no reply: the firmware's port?)"
            raise DeviceTimeout(
                f"{self.url}: tilt firmware did not answer within {timeout_s:.3g} s{why}"
            )
        with self._cond:
            if self._error is not None:
                err, self._error = self._error, None
                self.close(level=False)
                raise err
        return self

    def close(self, level: bool = True, timeout_s: float = 2.0) -> None:
        """Levels first, then stops the link threads. If the level could not be
        confirmed (no link, no reply, refused) the client is closed anyway and
        DeviceError says so: the firmware then levels by itself, when it notices the
        connection is gone or its watchdog runs out. Never blocks for much longer
        than `timeout_s`. `level=False` only lets go (for observers)."""
        if self._closed:
            return
        problem: str | None = None
        if level:
            if self.connected:
                try:
                    self.request("level", timeout_s=timeout_s)
                except DeviceError as e:
                    problem = str(e).removeprefix(f"{self.url}: ")
            elif self._supervisor is not None:
                problem = "not connected to the firmware"
        try:
            self._stop_threads(timeout_s)
        finally:
            if problem is not None:
                watchdog = (self._hello or {}).get("watchdog_s")
                within = f" within {watchdog:g} s" if isinstance(watchdog, int | float) else ""
                raise DeviceError(
                    f"{self.url}: could not level the tilt platform on close ({problem}); "
                    f"its firmware levels it by itself{within} once it hears nothing from "
                    "this client"
                )

    def _stop_threads(self, timeout_s: float) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._supervisor is not None and self._supervisor is not threading.current_thread():
            self._supervisor.join(timeout=timeout_s + 2.0)
        self._closed = True
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> TiltClient:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- TiltPlatform ------------------------------------------------------------------------

    def set_tilt(
        self,
        tilt_deg: float,
        direction_deg: float,
        rate_dps: float | None = None,
        *,
        heave_mm: float | None = None,
    ) -> None:
        args: dict[str, float] = {
            "tilt_deg": float(tilt_deg),
            "direction_deg": float(direction_deg),
        }
        if not (math.isfinite(args["tilt_deg"]) and math.isfinite(args["direction_deg"])):
            raise LimitError(f"tilt: angles must be finite, got {tilt_deg!r}, {direction_deg!r}")
        if abs(tilt_deg) > self.max_tilt_deg:
            raise LimitError(f"tilt {tilt_deg:g}° is outside ±{self.max_tilt_deg:g}°")
        if heave_mm is not None:
            limit = float(self._limit("max_heave_mm", 0.0))
            if not math.isfinite(heave_mm) or abs(heave_mm) > limit:
                raise LimitError(f"heave {heave_mm!r} mm is outside ±{limit:g} mm")
            args["heave_mm"] = float(heave_mm)
        args.update(self._rate_arg(rate_dps))
        self._command("set_tilt", args)

    def level(self, rate_dps: float | None = None) -> None:
        self._command("level", self._rate_arg(rate_dps))

    def state(self) -> TiltState:
        with self._cond:
            if self._state is not None:
                return self._state
            tilt, direction = 0.0, 0.0
            if self._desired is not None and self._desired[0] == "set_tilt":
                tilt = self._desired[1]["tilt_deg"]
                direction = self._desired[1]["direction_deg"]
            return TiltState(self._clock.now(), tilt, direction, None, None)

    # --- extras --------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        with self._cond:
            return (
                self._link is not None and not self._link.dead.is_set() and self._hello is not None
            )

    @property
    def hello(self) -> dict[str, Any] | None:
        with self._cond:
            return self._hello

    def raw_state(self) -> dict[str, Any] | None:
        """The last full get_state result (watchdog, pulses, IMU...), or None."""
        with self._cond:
            return self._raw

    def request(self, cmd: str, timeout_s: float | None = None, **args: float) -> dict[str, Any]:
        """Blocking request/reply, for the CLI and tests (not for the capture loop).
        Raises TiltCommandError if the firmware refuses, DeviceTimeout, DeviceError."""
        fut: Future[Reply] = Future()
        with self._cond:
            link = self._link
            if link is None or link.dead.is_set():
                raise DeviceError(f"{self.url}: not connected to the tilt firmware")
            rid = self._take_id()
            line = encode_request(rid, cmd, **args)
            self._outbox.append((rid, line, _Pending(cmd, "user", 0.0, fut), self._desired_seq))
            self._cond.notify_all()
        try:
            reply = fut.result(
                timeout=timeout_s if timeout_s is not None else self._request_timeout_s
            )
        except FutureTimeout:
            raise DeviceTimeout(f"{self.url}: no reply to {cmd} in time") from None
        if not reply.ok:
            raise TiltCommandError(self.url, cmd, reply.code, reply.message)
        return reply.result

    def relax(self) -> dict[str, Any]:
        with self._cond:
            self._desired = None  # don't re-assert a tilt over an explicit relax
        return self.request("relax")

    def calibrate_level(self, timeout_s: float = 10.0) -> dict[str, Any]:
        with self._cond:
            self._desired = None
        return self.request("calibrate_level", timeout_s=timeout_s)

    def wait_until_settled(self, timeout_s: float, min_age_s: float = 0.0) -> dict[str, Any]:
        """Block until a state newer than now says the motion finished; returns it."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        while time.monotonic() < deadline:
            raw = self.request("get_state")
            if not raw["moving"] and time.monotonic() - t0 >= min_age_s:
                return raw
            time.sleep(min(0.05, self._heartbeat_s))
        raise DeviceTimeout(f"{self.url}: tilt still moving after {timeout_s:.3g} s")

    # --- caller-side helpers -----------------------------------------------------------------

    def _limit(self, key: str, default: float) -> float:
        with self._cond:
            limits = (self._hello or {}).get("limits", {})
        return float(limits.get(key, default))

    def _rate_arg(self, rate_dps: float | None) -> dict[str, float]:
        rate = rate_dps if rate_dps is not None else self._rate
        if rate is None:
            return {}
        max_rate = self._limit("max_rate_dps", math.inf)
        if not math.isfinite(rate) or rate <= 0 or rate > max_rate:
            raise LimitError(f"tilt rate {rate!r}°/s is outside (0, {max_rate:g}]")
        return {"rate_dps": float(rate)}

    def _command(self, cmd: str, args: dict[str, float]) -> None:
        with self._cond:
            if self._closing or self._closed:
                raise DeviceError(f"{self.url}: tilt client is closed")
            if self._error is not None:
                err, self._error = self._error, None
                raise err
            if (
                self._down_since is not None
                and time.monotonic() - self._down_since > self._give_up_s
            ):
                raise DeviceError(
                    f"{self.url}: no link to the tilt firmware for "
                    f"{time.monotonic() - self._down_since:.1f} s (still retrying)"
                )
            self._desired = (cmd, args)
            self._desired_seq += 1
            self._cond.notify_all()

    def _take_id(self) -> int:
        rid = self._next_id
        self._next_id += 1
        return rid

    # --- supervisor thread -------------------------------------------------------------------

    def _supervise(self) -> None:
        backoff = 0.05
        while True:
            with self._cond:
                if self._closing:
                    break
                link = self._link
            if link is None or link.dead.is_set():
                if link is not None:
                    self._teardown(link)
                if not self._connect_once():
                    with self._cond:
                        self._cond.wait(backoff)
                    backoff = min(1.0, backoff * 2)
                    continue
                backoff = 0.05
                continue
            self._pump(link)
        with self._cond:
            link = self._link
        if link is not None:
            self._teardown(link)

    def _connect_once(self) -> bool:
        try:
            transport = open_link(self.url, self._connect_timeout_s)
        except DeviceError as e:
            log.debug("%s: connect failed: %s", self.url, e)
            with self._cond:
                self._connect_error = str(e)
            return False
        link = _Link(transport)
        with self._cond:
            self._connect_error = None
            self._link_seen = True
            if self._closing:
                transport.close()
                return False
            if self._hello is not None:
                self.reconnects += 1
            self._link = link
            self._hello = None
            self._sent_seq = self._acked_seq = 0  # whatever we asked before, ask again
            now = time.monotonic()
            # hello first; the first heartbeat right behind it gives connect() its state.
            for cmd, kind in (("hello", "hello"), ("get_state", "heartbeat")):
                rid = self._take_id()
                self._outbox.append((rid, encode_request(rid, cmd), _Pending(cmd, kind, now), 0))
            link.heartbeat_inflight = True
            link.heartbeat_sent_at = now
            self._last_heartbeat = now
        link.reader = threading.Thread(
            target=self._read_loop, args=(link,), name="tilt-reader", daemon=True
        )
        link.reader.start()
        return True

    def _teardown(self, link: _Link) -> None:
        link.dead.set()
        link.transport.close()
        if link.reader is not None and link.reader is not threading.current_thread():
            link.reader.join(timeout=2.0)
        with self._cond:
            for p in link.pending.values():
                if p.future is not None and not p.future.done():
                    p.future.set_exception(
                        DeviceError(f"{self.url}: link lost before the reply to {p.cmd}")
                    )
            for _, _, p, _ in self._outbox:
                if p.future is not None and not p.future.done():
                    p.future.set_exception(
                        DeviceError(f"{self.url}: link lost before sending {p.cmd}")
                    )
            self._outbox.clear()
            link.pending.clear()
            if self._link is link:
                self._link = None
                if self._down_since is None:
                    self._down_since = time.monotonic()
                    if not self._closing:
                        log.warning("%s: link to the tilt firmware lost; reconnecting", self.url)

    def _pump(self, link: _Link) -> None:
        """Wait for work, then write it. Runs on the supervisor thread only."""
        with self._cond:
            now = time.monotonic()
            if not self._work_ready(link, now) and not self._closing:
                self._cond.wait(max(0.0, self._next_wake(link, now) - now))
            if self._closing or link.dead.is_set():
                return
            now = time.monotonic()
            if link.heartbeat_inflight and now - link.heartbeat_sent_at > self._link_timeout_s:
                log.warning(
                    "%s: no reply to the heartbeat for %.1f s: dropping the link",
                    self.url,
                    now - link.heartbeat_sent_at,
                )
                link.dead.set()
                return
            batch = self._desired_request(link, now) if self._hello is not None else []
            # A request waits for any command issued before it (program order), even
            # while that command is held back behind one still in flight.
            while self._outbox and self._after_sent(self._outbox[0][3]):
                batch.append(self._outbox.pop(0)[:3])
            heartbeat_due = now >= self._last_heartbeat + self._heartbeat_s
            if self._hello is not None and not link.heartbeat_inflight and heartbeat_due:
                rid = self._take_id()
                hb = _Pending("get_state", "heartbeat", now)
                batch.append((rid, encode_request(rid, "get_state"), hb))
                link.heartbeat_inflight = True
                link.heartbeat_sent_at = now
                self._last_heartbeat = now
            for rid, _, p in batch:
                p.sent_at = now
                link.pending[rid] = p
        for _, line, _ in batch:
            try:
                link.transport.write(line)
            except DeviceError as e:
                log.warning("%s: write failed: %s", self.url, e)
                link.dead.set()
                return

    def _next_wake(self, link: _Link, now: float) -> float:
        if link.heartbeat_inflight:
            wake = link.heartbeat_sent_at + self._link_timeout_s
        else:
            wake = self._last_heartbeat + self._heartbeat_s
        if self._retry_at > now:
            wake = min(wake, self._retry_at)
        return wake

    def _after_sent(self, seq: int) -> bool:
        """Has the command with this sequence number gone out (or been withdrawn)?"""
        return self._desired is None or seq <= self._sent_seq

    def _work_ready(self, link: _Link, now: float) -> bool:
        if self._outbox and self._after_sent(self._outbox[0][3]):
            return True
        if self._hello is None:
            return False
        if not link.heartbeat_inflight and now >= self._last_heartbeat + self._heartbeat_s:
            return True
        return (
            self._desired is not None
            and not link.desired_inflight
            and self._desired_seq > self._sent_seq
            and now >= self._retry_at
        )

    def _desired_request(self, link: _Link, now: float) -> list[tuple[int, bytes, _Pending]]:
        if (
            self._desired is None
            or link.desired_inflight
            or self._desired_seq <= self._sent_seq
            or now < self._retry_at
        ):
            return []
        cmd, args = self._desired
        rid = self._take_id()
        link.desired_inflight = True
        self._sent_seq = self._desired_seq
        return [
            (
                rid,
                encode_request(rid, cmd, **args),
                _Pending(cmd, "desired", now, seq=self._desired_seq),
            )
        ]

    # --- reader thread ---------------------------------------------------------------------------

    def _read_loop(self, link: _Link) -> None:
        splitter = LineSplitter()
        while not link.dead.is_set():
            try:
                data = link.transport.read(4096, 0.25)
            except TransportTimeout:
                continue
            except (TransportError, DeviceError) as e:
                if not link.dead.is_set():
                    log.info("%s: %s", self.url, e)
                break
            try:
                lines = splitter.feed(data)
                for line in lines:
                    self._on_reply(link, decode_reply(line))
            except ReplyError as e:
                log.warning("%s: dropping the link: %s", self.url, e)
                break
            except Exception:  # a bug must cost this link, never the reader silently
                log.exception("%s: dropping the link after an error reading a reply", self.url)
                break
        link.dead.set()
        with self._cond:
            self._cond.notify_all()

    def _on_reply(self, link: _Link, reply: Reply) -> None:
        received = time.monotonic()
        with self._cond:
            p = link.pending.pop(reply.id, None) if isinstance(reply.id, int) else None
            if p is None:
                if not reply.ok:
                    log.warning(
                        "%s: firmware error without a request: %s %s",
                        self.url,
                        reply.code,
                        reply.message,
                    )
                return
            if p.kind == "user":
                if p.future is not None and not p.future.done():
                    p.future.set_result(reply)
            elif p.kind == "hello":
                self._on_hello(link, reply)
            elif p.kind == "auth":
                self._on_auth(link, p, reply)
            elif p.kind == "heartbeat":
                link.heartbeat_inflight = False
                if reply.ok:
                    self._on_state(reply.result, p.sent_at, received)
            elif p.kind == "desired":
                self._on_desired(link, p, reply, received)
            self._cond.notify_all()

    def _on_hello(self, link: _Link, reply: Reply) -> None:
        if not reply.ok:
            self._error = TiltCommandError(self.url, "hello", reply.code, reply.message)
            link.dead.set()
            return
        if reply.result.get("protocol") != PROTOCOL_VERSION:
            self._error = DeviceError(
                f"{self.url}: firmware speaks protocol {reply.result.get('protocol')!r}, "
                f"this client {PROTOCOL_VERSION}: deploy a matching firmware (rig tilt deploy)"
            )
            self._ready.set()
            link.dead.set()
            return
        auth = reply.result.get("auth") or {}
        if self._secret is not None:
            if not auth.get("required"):
                self._error = DeviceError(
                    f"{self.url}: this firmware takes control from anyone (no secret configured "
                    "on it), but this client has a secret file: refusing it, as it may not be "
                    "your platform. Deploy it with `rig tilt deploy --secret-file`."
                )
                self._ready.set()
                link.dead.set()
                return
            self._authenticate(link, reply.result, str(auth.get("nonce", "")))
            return
        self._set_hello(reply.result)

    def _authenticate(self, link: _Link, hello: dict[str, Any], nonce: str) -> None:
        """Challenge-response (PROTOCOL.md): prove we hold the secret without sending it,
        and check the firmware's answer proves it holds it too."""
        from rig.tiltplatform.auth import client_mac, server_mac

        assert self._secret is not None
        cnonce = secrets.token_hex(16)
        rid = self._take_id()
        line = encode_auth(rid, client_mac(self._secret, nonce), cnonce)
        pending = _Pending("auth", "auth", time.monotonic(), hello=hello)
        pending_expect = server_mac(self._secret, nonce, cnonce)
        pending.expect = pending_expect
        self._outbox.insert(0, (rid, line, pending, 0))
        self._cond.notify_all()

    def _on_auth(self, link: _Link, p: _Pending, reply: Reply) -> None:
        if not reply.ok:
            self._error = TiltCommandError(
                self.url, "auth", reply.code, reply.message + " (check [tilt] secret_file)"
            )
            self._ready.set()
            link.dead.set()
            return
        if not hmac.compare_digest(str(reply.result.get("server_mac", "")), p.expect):
            self._error = DeviceError(
                f"{self.url}: the firmware accepted our secret but could not prove it holds "
                "it: not your platform, refusing it"
            )
            self._ready.set()
            link.dead.set()
            return
        assert p.hello is not None
        self._set_hello(p.hello)
        self._last_heartbeat = 0.0  # the state before auth did not count: ask again now

    def _set_hello(self, hello: dict[str, Any]) -> None:
        self._hello = hello
        limits = hello.get("limits", {})
        self.max_tilt_deg = min(self._config_max_tilt, float(limits.get("max_tilt_deg", 15.0)))
        if self._down_since is not None and self.reconnects:
            log.info("%s: reconnected after %.2f s", self.url, time.monotonic() - self._down_since)
        self._down_since = None
        if self._hello.get("imu_warning"):
            log.warning("%s: %s", self.url, self._hello["imu_warning"])

    def _on_state(self, raw: dict[str, Any], sent: float, received: float) -> None:
        self._raw = raw
        cmd = raw["commanded"]
        meas = raw.get("measured") or {}
        # The firmware sampled somewhere inside the round trip: stamp its middle.
        now = self._clock.now()
        t = now - (received - sent) / 2.0
        self._state = TiltState(
            t=t,
            commanded_tilt_deg=float(cmd["tilt_deg"]),
            commanded_direction_deg=float(cmd["direction_deg"]),
            measured_tilt_deg=None if meas.get("tilt_deg") is None else float(meas["tilt_deg"]),
            measured_direction_deg=None
            if meas.get("direction_deg") is None
            else float(meas["direction_deg"]),
        )
        if not self._ready.is_set() and self._hello is not None:
            self._ready.set()
        # Control lost without our asking (watchdog tripped in a stall): ask again.
        if (
            raw.get("control") != "you"
            and self._desired is not None
            and self._acked_seq == self._desired_seq
            and self._acked_seq > 0
        ):
            log.warning(
                "%s: firmware dropped our command (watchdog %s): re-asserting",
                self.url,
                raw.get("watchdog", {}).get("state"),
            )
            self.reasserts += 1
            self._sent_seq = self._acked_seq = 0

    def _on_desired(self, link: _Link, p: _Pending, reply: Reply, received: float) -> None:
        link.desired_inflight = False
        if reply.ok:
            self._busy_since = None
            self._acked_seq = max(self._acked_seq, p.seq)
            return
        if reply.code in _BUSY_CODES:
            # Probably our own previous connection, still holding control until the
            # firmware's watchdog notices it is gone: retry for a while.
            if self._busy_since is None:
                self._busy_since = received
            if received - self._busy_since < self._busy_grace_s:
                self._retry_at = received + 0.1
                self._sent_seq = min(self._sent_seq, p.seq - 1)
                return
        self._busy_since = None
        self._error = TiltCommandError(self.url, p.cmd, reply.code, reply.message)
        log.warning("%s", self._error)
