"""TCP server: one thread, one `selectors` loop for every socket and the control tick.

A single thread means the device logic needs no locks and a slow client can
never hold up the servos: sockets are non-blocking, each connection has an
output buffer, and a client that stops reading is dropped once its buffer
passes a bound instead of stalling the loop.
"""

from __future__ import annotations

import contextlib
import logging
import os
import selectors
import socket
import time
from dataclasses import dataclass, field
from typing import Callable

from tiltfw.auth import Authenticator
from tiltfw.device import DEFERRED, Device, Reply
from tiltfw.protocol import (
    CONTROL_COMMANDS,
    ErrorCode,
    LineBuffer,
    ProtocolError,
    Request,
    encode_error,
    encode_result,
    parse_request,
)

log = logging.getLogger(__name__)

MAX_OUTBOX_BYTES = 256 * 1024
_WATCHED = object()  # selector data of the fd from stop_on_eof()
READ_CHUNK = 4096


@dataclass
class _Conn:
    id: int
    sock: socket.socket
    peer: str
    last_rx: float  # when a valid request last arrived (the idle timer)
    nonce: str = ""  # this connection's challenge, sent in hello
    authed: bool = False
    failed_auth: bool = False
    lines: LineBuffer = field(default_factory=LineBuffer)
    outbox: bytearray = field(default_factory=bytearray)


class Server:
    def __init__(
        self,
        device: Device,
        host: str,
        port: int,
        max_clients: int = 8,
        clock: Callable[[], float] = time.monotonic,
        secret: bytes | None = None,
        idle_s: float = 5.0,
    ) -> None:
        self.device = device
        self._clock = clock
        self._max_clients = max_clients
        self._auth = Authenticator(secret)
        self._idle_s = idle_s
        self._next_idle_check = 0.0
        self._sel = selectors.DefaultSelector()
        self._listener = socket.create_server((host, port), reuse_port=False)
        self._listener.setblocking(False)
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._conns: dict[int, _Conn] = {}
        self._next_id = 1
        self._stop = False
        self._watched_fd: int | None = None

    def stop_on_eof(self, fd: int) -> None:
        """Stop (levelling first) once `fd` reads end of file. A launcher passes the
        read end of a pipe as stdin and keeps the write end: when the launcher dies,
        however it dies, the pipe closes and the firmware does not live on orphaned."""
        self._watched_fd = fd
        self._sel.register(fd, selectors.EVENT_READ, _WATCHED)

    @property
    def url(self) -> str:
        host, port = self._listener.getsockname()[:2]
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    def request_stop(self) -> None:
        """Safe from a signal handler: the loop notices within one tick."""
        self._stop = True

    # --- main loop -----------------------------------------------------------------------

    def serve_forever(self) -> None:
        period = 1.0 / self.device.cfg.control_hz
        now = self._clock()
        self.device.start(now)
        next_tick = now + period
        try:
            while not self._stop:
                self._poll(max(0.0, next_tick - self._clock()))
                now = self._clock()
                if now >= next_tick:
                    self._deliver(self.device.tick(now))
                    self._close_idle(now)
                    next_tick += period
                    if next_tick < now:  # fell behind (e.g. suspended): don't burst
                        next_tick = now + period
            self._shutdown()
        finally:
            self.close()

    def _shutdown(self) -> None:
        """Ramp to level at the normal rate, still answering clients, then stop."""
        log.info("shutting down: levelling")
        period = 1.0 / self.device.cfg.control_hz
        now = self._clock()
        self._deliver(self.device.begin_shutdown(now))
        deadline = now + self.device.cfg.shutdown_timeout_s
        while not self.device.shutdown_complete and self._clock() < deadline:
            self._poll(period)
            self._deliver(self.device.tick(self._clock()))
        self._flush_outboxes(0.2)

    def close(self) -> None:
        for c in list(self._conns.values()):
            self._drop(c, "server closing")
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(self._listener)
        self._listener.close()
        self._sel.close()
        self.device.close()

    # --- I/O ---------------------------------------------------------------------------------

    def _poll(self, timeout: float) -> None:
        for key, mask in self._sel.select(timeout):
            if key.data is None:
                self._accept()
                continue
            if key.data is _WATCHED:
                self._check_watched()
                continue
            conn: _Conn = key.data
            if mask & selectors.EVENT_READ:
                self._read(conn)
            if mask & selectors.EVENT_WRITE and conn.id in self._conns:
                self._write(conn)

    def _check_watched(self) -> None:
        fd = self._watched_fd
        assert fd is not None
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            log.info("stdin closed: the launching process is gone")
            self._sel.unregister(fd)
            self._watched_fd = None
            self.request_stop()

    def _accept(self) -> None:
        try:
            sock, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small lines, now
        peer = f"{addr[0]}:{addr[1]}"
        if len(self._conns) >= self._max_clients and not self._evict_one():
            with contextlib.suppress(OSError):
                sock.send(
                    encode_error(
                        None, ErrorCode.TOO_MANY_CLIENTS, f"at most {self._max_clients} connections"
                    )
                )
            sock.close()
            return
        conn = _Conn(self._next_id, sock, peer, self._clock(), self._auth.nonce())
        self._next_id += 1
        self._conns[conn.id] = conn
        self._sel.register(sock, selectors.EVENT_READ, conn)
        self.device.connect(conn.id, peer)
        log.info("client %d connected from %s", conn.id, peer)

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(conn, f"read error: {e}")
            return
        if not data:
            self._drop(conn, "closed by peer")
            return
        for item in conn.lines.feed(data):
            if conn.id not in self._conns:
                return
            if item is LineBuffer.TOO_LONG:
                self._send(
                    conn,
                    encode_error(
                        None,
                        ErrorCode.LINE_TOO_LONG,
                        "line longer than 4096 bytes; discarded up to the next newline",
                    ),
                )
                continue
            self._dispatch(conn, item)

    def _evict_one(self) -> bool:
        """Make room for a new connection: drop the oldest one that neither holds control
        nor has authenticated. Connections are cheap to open, so without this anyone
        could fill the slots and lock the real controller out (it connects anew after
        every Wi-Fi drop); with it a newcomer always gets a slot, and only a client that
        proved it holds the secret, or the controller, keeps its slot for sure."""
        controller = self.device.controller
        for c in sorted(self._conns.values(), key=lambda c: c.last_rx):
            if not c.authed and c.id != controller:
                self._send(
                    c,
                    encode_error(
                        None,
                        ErrorCode.TOO_MANY_CLIENTS,
                        f"at most {self._max_clients} connections: the least recently active "
                        "connection that has not authenticated is closed to make room",
                    ),
                )
                self._drop(c, "evicted for a new connection")
                return True
        return False

    def _close_idle(self, now: float) -> None:
        if now < self._next_idle_check:
            return
        self._next_idle_check = now + min(0.5, self._idle_s / 4)
        controller = self.device.controller
        for c in list(self._conns.values()):
            if c.id != controller and now - c.last_rx > self._idle_s:
                self._send(
                    c,
                    encode_error(
                        None,
                        ErrorCode.IDLE,
                        f"no valid request for {self._idle_s:g} s: closing this connection",
                    ),
                )
                self._drop(c, "idle")

    def _dispatch(self, conn: _Conn, line: bytes) -> None:
        now = self._clock()
        request_id = None
        try:
            req = parse_request(line)
            request_id = req.id
            conn.last_rx = now
            result = self._handle(conn, req, now)
        except ProtocolError as e:
            self._send(
                conn,
                encode_error(e.request_id if request_id is None else request_id, e.code, e.message),
            )
            if conn.failed_auth:
                self._drop(conn, "failed authentication")
            return
        except Exception as e:  # a bug must not take the servo loop down with it
            log.exception("internal error handling %r", line[:200])
            self._send(
                conn, encode_error(request_id, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}")
            )
            return
        if result is not DEFERRED:
            assert isinstance(result, dict)
            self._send(conn, encode_result(request_id, result))

    def _handle(self, conn: _Conn, req: Request, now: float) -> object:
        """Authentication wraps the device: `auth` is answered here, control commands
        need it when a secret is configured, and hello carries the challenge."""
        if req.cmd == "auth":
            try:
                reply = self._auth.check(conn.nonce, req.args["mac"], req.args["cnonce"])
            except ProtocolError:
                conn.failed_auth = True  # one try per connection (and per nonce)
                raise
            conn.authed = True
            log.info("client %d (%s) authenticated", conn.id, conn.peer)
            return reply
        if req.cmd in CONTROL_COMMANDS and self._auth.required and not conn.authed:
            raise ProtocolError(
                ErrorCode.UNAUTHORIZED,
                f"{req.cmd}: this firmware gives control only to a client that proved it "
                "holds the shared secret (auth, see PROTOCOL.md); this connection may still "
                "use hello, get_state and ping",
                req.id,
            )
        result = self.device.handle(conn.id, req, now)
        if req.cmd == "hello" and isinstance(result, dict):
            result["auth"] = self._auth.hello(conn.nonce, conn.authed)
        return result

    def _deliver(self, replies: list[Reply]) -> None:
        for conn_id, request_id, result in replies:
            conn = self._conns.get(conn_id)
            if conn is None:
                continue
            if isinstance(result, ProtocolError):
                self._send(conn, encode_error(request_id, result.code, result.message))
            else:
                self._send(conn, encode_result(request_id, result))

    def _send(self, conn: _Conn, data: bytes) -> None:
        if not conn.outbox:
            try:
                n = conn.sock.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as e:
                self._drop(conn, f"write error: {e}")
                return
            data = data[n:]
            if not data:
                return
        conn.outbox += data
        if len(conn.outbox) > MAX_OUTBOX_BYTES:
            self._drop(conn, "not reading its replies")
            return
        self._sel.modify(conn.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, conn)

    def _write(self, conn: _Conn) -> None:
        try:
            n = conn.sock.send(conn.outbox)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(conn, f"write error: {e}")
            return
        del conn.outbox[:n]
        if not conn.outbox:
            self._sel.modify(conn.sock, selectors.EVENT_READ, conn)

    def _flush_outboxes(self, timeout: float) -> None:
        deadline = self._clock() + timeout
        while any(c.outbox for c in self._conns.values()) and self._clock() < deadline:
            self._poll(0.02)

    def _drop(self, conn: _Conn, why: str) -> None:
        if self._conns.pop(conn.id, None) is None:
            return
        log.info("client %d (%s) dropped: %s", conn.id, conn.peer, why)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(conn.sock)
        conn.sock.close()
        self.device.disconnect(conn.id, self._clock())
