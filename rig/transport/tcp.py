"""`tcp://host:port`: the e-puck2's Wi-Fi socket, bridges, emulators on loopback.

Also a small listener for emulators, so both ends of a test use real sockets.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time

from rig.transport import TransportError, TransportTimeout
from rig.transport.url import parse


class TcpTransport:
    def __init__(self, url: str, sock: socket.socket, write_timeout_s: float) -> None:
        self.url = url
        self._sock = sock
        self._write_timeout_s = write_timeout_s
        self._closed = False
        # Small command packets must leave now, not after Nagle's 40 ms delay.
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno()

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + self._write_timeout_s
        while view:
            if self._closed:
                raise TransportError(f"{self.url}: link closed")
            try:
                n = self._sock.send(view)
                view = view[n:]
                continue
            except BlockingIOError:
                pass
            except OSError as e:
                raise TransportError(f"{self.url}: write failed: {e.strerror or e}") from e
            left = deadline - time.monotonic()
            if left <= 0:
                raise TransportTimeout(
                    f"{self.url}: peer stopped accepting data for {self._write_timeout_s:.3g} s"
                )
            try:
                select.select([], [self._sock], [], min(left, 0.05))
            except (OSError, ValueError) as e:
                raise TransportError(f"{self.url}: link closed ({e})") from e

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            if self._closed:
                raise TransportError(f"{self.url}: link closed")
            try:
                data = self._sock.recv(max_bytes)
            except BlockingIOError:
                data = None
            except OSError as e:
                raise TransportError(f"{self.url}: read failed: {e.strerror or e}") from e
            if data is not None:
                if not data:
                    raise TransportError(f"{self.url}: connection closed by the peer")
                return data
            left = deadline - time.monotonic()
            if left <= 0:
                raise TransportTimeout(f"{self.url}: nothing received in {timeout_s:.3g} s")
            try:
                # 50 ms slices: notice a close() from another thread promptly.
                select.select([self._sock], [], [], min(left, 0.05))
            except (OSError, ValueError) as e:
                raise TransportError(f"{self.url}: link closed ({e})") from e

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()


def _parse_tcp(url: str, default_port: int | None) -> tuple[str, int]:
    u = parse(url, "tcp")
    u.take(set())
    port = u.port or default_port
    if not u.host or port is None:
        raise TransportError(f"{url}: expected tcp://HOST:PORT")
    if u.path not in ("", "/"):
        raise TransportError(f"{url}: expected tcp://HOST:PORT, with nothing after the port")
    return u.host, port


def check_tcp(url: str, default_port: int | None = None) -> None:
    _parse_tcp(url, default_port)


def open_tcp(url: str, timeout_s: float, default_port: int | None = None) -> TcpTransport:
    host, port = _parse_tcp(url, default_port)
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except TimeoutError as e:
        raise TransportTimeout(f"{url}: no answer from {host}:{port} in {timeout_s:.3g} s") from e
    except OSError as e:
        raise TransportError(f"{url}: cannot connect to {host}:{port}: {e.strerror or e}") from e
    return TcpTransport(url, sock, write_timeout_s=timeout_s)


class TcpListener:
    """A loopback server socket for emulators; `accept()` yields TcpTransports."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(4)
        self._sock.setblocking(False)
        self.host, self.port = self._sock.getsockname()[:2]
        self._closed = False

    @property
    def url(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    def accept(self, timeout_s: float) -> TcpTransport | None:
        """A connection, or None if none came within timeout_s or the listener closed."""
        if self._closed:
            return None
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout_s)
        except (OSError, ValueError):
            return None
        if not ready:
            return None
        try:
            conn, peer = self._sock.accept()
        except (BlockingIOError, OSError):
            return None
        return TcpTransport(f"tcp://{peer[0]}:{peer[1]}", conn, write_timeout_s=5.0)

    def close(self) -> None:
        self._closed = True
        self._sock.close()
