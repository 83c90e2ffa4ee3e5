"""`mem://NAME`: an in-memory connected pair, a real backend for tests.

`mem_pair()` returns both ends, like `socket.socketpair()`. To hand one end to code
that only takes a URL, `mem_listen(NAME)` returns the device end and registers the
other, which `open_transport("mem://NAME")` then claims (once).
Closing either end closes the link for both, as a dropped cable would: the peer
still reads what was already sent, then gets TransportError.
"""

from __future__ import annotations

import itertools
import threading
import time

from rig.transport import TransportError, TransportTimeout


class _Pipe:
    def __init__(self) -> None:
        self.buf = bytearray()
        self.closed = False
        self.cond = threading.Condition()


class MemTransport:
    def __init__(self, url: str, rx: _Pipe, tx: _Pipe) -> None:
        self.url = url
        self._rx = rx
        self._tx = tx

    def write(self, data: bytes) -> None:
        with self._tx.cond:
            if self._tx.closed:
                raise TransportError(f"{self.url}: link closed")
            self._tx.buf += data
            self._tx.cond.notify_all()

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._rx.cond:
            while not self._rx.buf:
                if self._rx.closed:
                    raise TransportError(f"{self.url}: link closed")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TransportTimeout(f"{self.url}: nothing received in {timeout_s:.3g} s")
                self._rx.cond.wait(left)
            out = bytes(self._rx.buf[:max_bytes])
            del self._rx.buf[:max_bytes]
            return out

    def close(self) -> None:
        for p in (self._rx, self._tx):
            with p.cond:
                p.closed = True
                p.cond.notify_all()


_counter = itertools.count(1)
_pending: dict[str, MemTransport] = {}
_lock = threading.Lock()


def mem_pair(name: str | None = None) -> tuple[MemTransport, MemTransport]:
    """Two connected ends: what one writes the other reads."""
    url = f"mem://{name or f'pair{next(_counter)}'}"
    a_to_b, b_to_a = _Pipe(), _Pipe()
    return MemTransport(url, rx=b_to_a, tx=a_to_b), MemTransport(url, rx=a_to_b, tx=b_to_a)


def mem_listen(name: str) -> MemTransport:
    """Make a pair, keep one end for `open_transport("mem://NAME")`, return the other."""
    host_end, device_end = mem_pair(name)
    with _lock:
        if name in _pending:
            raise TransportError(f"mem://{name}: already listening")
        _pending[name] = host_end
    return device_end


def check_mem(url: str, default_port: int | None = None) -> None:
    if not url.partition("://")[2].split("?")[0].strip("/"):
        raise TransportError(f"{url}: expected mem://NAME")


def open_mem(url: str, timeout_s: float) -> MemTransport:
    name = url.partition("://")[2].split("?")[0].strip("/")
    with _lock:
        end = _pending.pop(name, None)
    if end is None:
        raise TransportError(f"{url}: nothing listening (call mem_listen({name!r}) first)")
    return end
