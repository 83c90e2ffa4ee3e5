"""A Transport over raw file descriptors, and pty pairs for emulators.

Emulators sit on the master side of a pty (or on stdin/stdout when run over SSH)
and the real driver opens the slave path with `serial://`, so the driver exercises
exactly the code it uses on /dev/ttyACM0 or /dev/rfcomm0.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
import tty
from dataclasses import dataclass

from rig.transport import TransportError, TransportTimeout


class FdTransport:
    """Reads from `rfd`, writes to `wfd` (the same fd for a pty master)."""

    def __init__(self, url: str, rfd: int, wfd: int | None = None, owns: bool = True) -> None:
        self.url = url
        self._rfd = rfd
        self._wfd = rfd if wfd is None else wfd
        self._owns = owns
        self._closed = False

    def fileno(self) -> int:
        return self._rfd

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            if self._closed:
                raise TransportError(f"{self.url}: link closed")
            try:
                n = os.write(self._wfd, view)
            except BlockingIOError:
                select.select([], [self._wfd], [], 0.05)
                continue
            except OSError as e:
                raise TransportError(f"{self.url}: write failed: {e.strerror or e}") from e
            view = view[n:]

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            if self._closed:
                raise TransportError(f"{self.url}: link closed")
            left = deadline - time.monotonic()
            # Wake at least every 50 ms so a close() from another thread is noticed.
            try:
                ready, _, _ = select.select([self._rfd], [], [], max(0.0, min(left, 0.05)))
            except (OSError, ValueError) as e:
                raise TransportError(f"{self.url}: link closed ({e})") from e
            if ready:
                try:
                    data = os.read(self._rfd, max_bytes)
                except BlockingIOError:
                    continue
                except OSError as e:
                    # EIO on a pty master: the slave side was closed by every user.
                    if e.errno == errno.EIO:
                        raise TransportError(f"{self.url}: peer closed the pty") from e
                    raise TransportError(f"{self.url}: read failed: {e.strerror or e}") from e
                if not data:
                    raise TransportError(f"{self.url}: end of stream")
                return data
            if left <= 0:
                raise TransportTimeout(f"{self.url}: nothing received in {timeout_s:.3g} s")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._owns:
            for fd in {self._rfd, self._wfd}:
                with contextlib.suppress(OSError):
                    os.close(fd)


@dataclass
class PtyPair:
    """`master` is the emulator's end; `slave_path` goes into a `serial://` URL."""

    master: FdTransport
    slave_path: str
    _slave_fd: int

    @property
    def url(self) -> str:
        return f"serial://{self.slave_path}"

    def close(self) -> None:
        self.master.close()
        with contextlib.suppress(OSError):
            os.close(self._slave_fd)


def open_pty(keep_slave_open: bool = True) -> PtyPair:
    """A raw-mode pty pair. Raw mode matters: a cooked pty would echo, translate
    CR to LF and swallow ^C/^D bytes, all of which are legal in binary protocols.
    Keeping our own slave fd open means the master never sees EIO between two
    driver connections (open, close, reopen the serial path)."""
    master_fd, slave_fd = os.openpty()
    tty.setraw(slave_fd)
    path = os.ttyname(slave_fd)
    if not keep_slave_open:
        os.close(slave_fd)
        slave_fd = -1
    master = FdTransport(f"pty://{path}", master_fd)
    return PtyPair(master=master, slave_path=path, _slave_fd=slave_fd)


def stdio_transport() -> FdTransport:
    """stdin/stdout as a Transport, for an emulator run as an SSH command."""
    return FdTransport("stdio://", 0, 1, owns=False)
