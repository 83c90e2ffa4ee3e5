"""Framing helpers over any Transport: exact counts, terminators, draining.

Every call takes one overall deadline (not a per-read timeout), so a device that
trickles one byte a second still times out when the caller said it would.
"""

from __future__ import annotations

import time

from rig.transport import Transport, TransportError, TransportTimeout


class StreamReader:
    def __init__(self, transport: Transport) -> None:
        self.transport = transport
        self._buf = bytearray()

    @property
    def url(self) -> str:
        return self.transport.url

    def buffered(self) -> bytes:
        return bytes(self._buf)

    def discard(self) -> bytes:
        """Drop what is buffered (stale bytes before a new command); return it."""
        out = bytes(self._buf)
        self._buf.clear()
        return out

    def _fill(self, deadline: float, what: str, timeout_s: float) -> None:
        left = deadline - time.monotonic()
        try:
            self._buf += self.transport.read(4096, max(0.0, left))
        except TransportTimeout:
            got = ""
            if self._buf:
                got = f"; had {len(self._buf)} bytes: {bytes(self._buf[:32]).hex(' ')}"
            raise TransportTimeout(
                f"{self.url}: no complete {what} within {timeout_s:.3g} s{got}"
            ) from None

    def read_exactly(self, n: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        while len(self._buf) < n:
            self._fill(deadline, f"{n}-byte reply", timeout_s)
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def read_until(self, terminator: bytes, timeout_s: float, max_bytes: int = 4096) -> bytes:
        """Bytes up to and including `terminator`. More than `max_bytes` without one
        is a stream out of sync: raise rather than buffer forever."""
        deadline = time.monotonic() + timeout_s
        start = 0
        while True:
            i = self._buf.find(terminator, start)
            if i >= 0:
                end = i + len(terminator)
                out = bytes(self._buf[:end])
                del self._buf[:end]
                return out
            if len(self._buf) > max_bytes:
                junk = bytes(self._buf[:32]).hex(" ")
                self._buf.clear()
                raise TransportError(
                    f"{self.url}: more than {max_bytes} bytes without {terminator!r} "
                    f"(starts {junk}); stream out of sync"
                )
            start = max(0, len(self._buf) - len(terminator) + 1)
            self._fill(deadline, f"{terminator!r}-terminated reply", timeout_s)

    def drain(self, quiet_s: float, max_s: float) -> bytes:
        """Read until nothing arrives for `quiet_s` (or `max_s` in all): banners,
        stale replies. Returns what was drained, including anything buffered."""
        out = bytearray(self._buf)
        self._buf.clear()
        deadline = time.monotonic() + max_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return bytes(out)
            try:
                out += self.transport.read(4096, min(quiet_s, left))
            except TransportTimeout:
                return bytes(out)
