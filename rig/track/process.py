"""The simulated sweep's tracker in a process of its own.

`ProcessRunner` keeps `InlineRunner`'s contract exactly (frame n's result is taken
at frame n + 1, and `take` waits for it), so a simulated session is the same bytes,
but the tracking is done by a worker process while the capture thread renders the
next frame. A thread would not do: most of the tracker's time is spent in Python
between small NumPy calls, holding the GIL the capture thread needs.

The frame reaches the worker through memory both map (one slot: a job is taken before
the next is submitted), everything else over a socket pair. The worker ignores
Ctrl-C (the sweep's own handler stops it through `close`) and ends when the socket
closes, so it never outlives the sweep's process.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import signal
import socket
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

import rig
from rig.spawn import boot, spawn
from rig.track.dish import DishTracker
from rig.track.runner import TrackJob, TrackResult, run_job

_NO_IMAGE = np.empty((0, 0, 3), np.uint8)
# the worker imports the rig package the sweep runs (a source tree put on sys.path by
# a script, say), and finds an installed one where it is
# a Ctrl-C while it starts too (rig.spawn)
_BOOT = boot(
    "import sys; root = sys.argv[1]; root in sys.path or sys.path.insert(0, root); "
    "from rig.track.process import serve_fd; serve_fd(int(sys.argv[2]))",
    (signal.SIGINT,),
)
_JOIN_S = 2.0


class TrackerProcessError(RuntimeError):
    """The worker failed or ended; the message says how."""


class _Slot:
    """An image buffer in memory both processes map: an anonymous file whose
    descriptor is handed to the worker over the socket (no name to clean up)."""

    def __init__(self, shape: tuple[int, ...], dtype: np.dtype[Any]) -> None:
        self.shape, self.dtype = shape, dtype
        self.size = max(1, int(np.prod(shape)) * dtype.itemsize)
        if hasattr(os, "memfd_create"):
            self.fd = os.memfd_create("rig-track-frame")
        else:
            fd, path = tempfile.mkstemp(prefix="rig-track-frame")
            os.unlink(path)
            self.fd = fd
        os.ftruncate(self.fd, self.size)
        self.map = mmap.mmap(self.fd, self.size)
        self.array: np.ndarray = np.ndarray(shape, dtype, buffer=self.map)

    def fits(self, image: np.ndarray) -> bool:
        return image.shape == self.shape and image.dtype == self.dtype

    def close(self) -> None:
        del self.array  # the map cannot close while a view of it lives
        self.map.close()
        os.close(self.fd)


class ProcessRunner:
    @staticmethod
    def available() -> bool:
        """Whether this platform can pass the frame buffer to a worker (Unix)."""
        return hasattr(socket, "send_fds") and hasattr(socket, "AF_UNIX")

    def __init__(self, tracker: DishTracker) -> None:
        # a plain child interpreter, not multiprocessing's spawn: that re-runs the
        # caller's main script, which a script calling run_sweep at top level breaks
        self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        root = str(Path(rig.__file__).resolve().parents[1])  # where this rig was found
        with theirs:
            self._proc = spawn(
                [sys.executable, "-c", _BOOT, root, str(theirs.fileno())],
                (signal.SIGINT,),
                pass_fds=[theirs.fileno()],
                stdin=subprocess.DEVNULL,
            )
        self._conn = Connection(os.dup(self._sock.fileno()))
        self._slot: _Slot | None = None
        self._busy = False
        self.skipped = 0
        self._send(("tracker", tracker))

    def submit(self, job: TrackJob) -> None:
        if self._busy:
            self._receive()  # as InlineRunner: an untaken result is replaced
        image, slot = job.image, self._slot
        if slot is None or not slot.fits(image):
            if slot is not None:
                slot.close()
            slot = self._slot = _Slot(image.shape, image.dtype)
            self._send(("frame", image.shape, image.dtype.str))
            fd = slot.fd
            self._guard(lambda: socket.send_fds(self._sock, [b"f"], [fd]))
        np.copyto(slot.array, image)
        self._send(("job", replace(job, image=_NO_IMAGE)))
        self._busy = True

    def take(self) -> TrackResult | None:
        if not self._busy:
            return None
        return self._receive()

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._conn.send(("stop",))
        try:
            self._proc.wait(_JOIN_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._conn.close()
        self._sock.close()
        if self._slot is not None:
            self._slot.close()
            self._slot = None

    def _send(self, msg: tuple[object, ...]) -> None:
        self._guard(lambda: self._conn.send(msg))

    def _guard(self, fn: Callable[[], object]) -> None:
        try:
            fn()
        except (OSError, ValueError) as e:
            raise TrackerProcessError(
                f"the dish tracker's process has ended (exit code {self._proc.poll()}): {e}"
            ) from e

    def _receive(self) -> TrackResult:
        self._busy = False
        try:
            kind, value = self._conn.recv()
        except (EOFError, OSError) as e:
            raise TrackerProcessError(
                f"the dish tracker's process ended (exit code {self._proc.poll()})"
            ) from e
        if kind != "ok":
            raise TrackerProcessError(f"the dish tracker failed:\n{value}")
        assert isinstance(value, TrackResult)
        return value


def _serve(sock: socket.socket) -> None:
    """The worker: the tracker, then frame buffers and jobs in and results out, until
    told to stop or the connection closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(os.dup(sock.fileno()))
    tracker: DishTracker | None = None
    image: np.ndarray | None = None
    buf: mmap.mmap | None = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        kind = msg[0]
        if kind == "tracker":
            tracker = msg[1]
        elif kind == "frame":
            _, shape, dtype = msg
            _, fds, _, _ = socket.recv_fds(sock, 1, 1)
            del image
            if buf is not None:
                buf.close()
            dt = np.dtype(dtype)
            buf = mmap.mmap(fds[0], max(1, int(np.prod(shape)) * dt.itemsize))
            os.close(fds[0])  # the map keeps the memory
            image = np.ndarray(shape, dt, buffer=buf)
        elif kind == "job" and tracker is not None and image is not None:
            try:
                reply: tuple[str, object] = ("ok", run_job(tracker, replace(msg[1], image=image)))
            except Exception:
                reply = ("error", traceback.format_exc())
            conn.send(reply)
        else:
            return


def serve_fd(fd: int) -> None:
    """The worker's entry point: serve on the inherited socket `fd`."""
    _serve(socket.socket(fileno=fd))


if __name__ == "__main__":
    serve_fd(int(sys.argv[1]))
