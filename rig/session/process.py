"""The recorder in a process of its own: JPEG encoding, JSON, MCAP and zstd beside
the capture process, so recording takes neither its cores' time slices nor its GIL.

`RecorderProcess` has the thread recorder's contract (rig.session.recorder): every
message and image is written, in the order given, by the same SessionWriter code
with the same JPEG encoder and quality, so the session holds the same messages
byte for byte. The capture loop only queues (rig.session.recorder.Handoff); a
forwarding thread copies each frame into a ring of image slots in memory both
processes map (an anonymous file handed over the socket; NumPy's copy releases the
GIL) and sends it with the messages queued before it in one batch. When every slot
still waits to be encoded, the forwarder waits, the queue fills and the capture loop
waits, as it does for the thread recorder.

The worker ignores Ctrl-C, SIGHUP and SIGTERM (the sweep's own handlers finish the
session through `close`) and, when the capture process ends without closing,
finishes the file with what it was given: a linear reader recovers all of it.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import traceback
from collections.abc import Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

import rig
from rig.session.recorder import Handoff, Recorder, RecorderError, encode_jpeg
from rig.session.writer import SessionWriter
from rig.spawn import boot, spawn

# Ctrl-C, a hang-up or SIGTERM to the process group reach the sweep too, which then
# closes the recording; a worker killed by them would leave the file unfinished. Ignored
# from the worker's start (rig.spawn: blocked across its spawn, not only once imported)
_IGNORED = (signal.SIGINT, signal.SIGHUP, signal.SIGTERM)
_BOOT = boot(
    "import sys; root = sys.argv[1]; root in sys.path or sys.path.insert(0, root); "
    "from rig.session.process import serve_fd; serve_fd(int(sys.argv[2]))",
    _IGNORED,
)
_STOP = object()
SLOTS = 8  # frames the worker may be behind before the capture loop waits


class RecorderProcess:
    @staticmethod
    def available() -> bool:
        """Whether this platform can pass the image ring to a worker (Unix)."""
        return hasattr(socket, "send_fds") and hasattr(socket, "AF_UNIX")

    def __init__(
        self,
        path: str | Path,
        jpeg_quality: int = 92,
        *,
        flush_every_s: float = 1.0,
        profile: str = "",
        depth: int = 32,
        linger_s: float = 0.05,
        slots: int = SLOTS,
    ) -> None:
        self.path = Path(path)
        self.images = 0
        self.bytes_images = 0
        self.worker_cpu_s = 0.0  # the worker's own CPU time, known after close
        self._slots = slots
        try:  # opened here: a path that cannot be written fails at once, with no worker
            self.path.parent.mkdir(parents=True, exist_ok=True)
            out = self.path.open("wb")
        except OSError as e:
            raise OSError(f"cannot record to {self.path}: {type(e).__name__}: {e}") from None
        with out:  # the worker gets its own descriptor of the file
            self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
            root = str(Path(rig.__file__).resolve().parents[1])  # the rig this one is
            with theirs:
                try:
                    self._proc = spawn(
                        [sys.executable, "-c", _BOOT, root, str(theirs.fileno())],
                        _IGNORED,
                        pass_fds=[theirs.fileno()],
                        stdin=subprocess.DEVNULL,
                    )
                except OSError as e:  # fork's EAGAIN or ENOMEM: the empty file goes too
                    self._sock.close()
                    self.path.unlink(missing_ok=True)
                    raise OSError(
                        f"cannot record to {self.path}: could not start the recorder's "
                        f"process: {e.strerror or e}"
                    ) from None
            self._conn = Connection(os.dup(self._sock.fileno()))
            self._ring: _Ring | None = None
            self._free: list[int] = []
            self._queue = Handoff(depth, linger_s)
            self._epoch = 0
            self._epochs_due = 0  # metadata records whose reply (the epoch) is still to come
            self._error: str | None = None
            self._closed = False
            self._send(("open", str(self.path), flush_every_s, profile, jpeg_quality))
            fd = out.fileno()
            self._guard(lambda: socket.send_fds(self._sock, [b"o"], [fd]))
        # nothing waits for the worker's interpreter to start (a quarter of a second of
        # imports): what is sent meanwhile waits in the socket, and its first frames in
        # the ring, while the sweep sets up and renders
        self._thread = threading.Thread(target=self._forward, name="rig-recorder", daemon=True)
        self._thread.start()

    # --- the writer's part: metadata before the first message ---------------------------

    def metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record, before the first message (written first by the worker)."""
        self._send(("meta", name, {str(k): str(v) for k, v in values.items()}))
        self._epochs_due += 1

    @property
    def epoch_ns(self) -> int:
        """The session's epoch (rig.session.writer), once the worker has written the
        metadata sent so far. Asked before the first message, as the sweep does: the
        forwarding thread does not use the connection until then."""
        while self._epochs_due:
            self._pump(block=True)
        return self._epoch

    # --- the recorder's part: queued for the forwarding thread -----------------------------

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        self._check_alive()
        self._queue.put(("msg", topic, t, dict(data)), wake=False)

    def image(self, seq: int, t: float, image: np.ndarray) -> None:
        self._check_alive()
        self._queue.put(("img", seq, t, image), wake=True)

    def _check_alive(self) -> None:
        # a worker that died (at its start, say) is said at the next record, not at the
        # first batch the forwarding thread fails to send
        if self._closed:
            raise RecorderError(f"recording to {self.path}: the recorder is closed")
        if self._error is None and (code := self._proc.poll()) is not None:
            self._error = f"the recorder's process ended (exit code {code}; its stderr says why)"
        self._check()

    def close(self) -> None:
        """Send everything, let the worker finish the file, then report its error."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP, wake=True)
        self._thread.join()
        try:
            self._send(("close",))
            while self._pump(block=True) != "closed":
                pass
        except RecorderError:
            pass  # the worker ended early: its error is reported below
        finally:
            self._end()
        self._check()

    def _forward(self) -> None:
        """The forwarding thread: each batch queued, its frames copied into free slots
        of the ring (the copy releases the GIL), sent to the worker in one message."""
        while True:
            wire: list[tuple[Any, ...]] = []
            stop = False
            for item in self._queue.take():
                if item is _STOP:
                    stop = True
                    break
                if self._error is not None:
                    continue  # drain so the capture loop never waits forever
                try:
                    wire.append(item if item[0] == "msg" else self._frame(item, wire))
                except RecorderError:
                    pass  # its reason is self._error already
                except BaseException as e:
                    self._error = self._error or f"{type(e).__name__}: {e}"
            try:
                if wire and self._error is None:
                    self._send(("batch", wire))
                while self._conn.poll():  # acknowledgements: read, so the worker never waits
                    self._pump(block=False)
            except RecorderError:
                pass
            except BaseException as e:
                self._error = self._error or f"{type(e).__name__}: {e}"
            if stop:
                return

    def _frame(self, item: tuple[Any, ...], wire: list[tuple[Any, ...]]) -> tuple[Any, ...]:
        _, seq, t, image = item
        ring = self._ring
        if ring is None and image.dtype == np.uint8 and image.ndim == 3:
            ring = self._open_ring(image)
        if ring is None or not ring.fits(image):
            # a frame of another size than the ring's: sent whole (never in a sweep)
            return ("raw", seq, t, np.ascontiguousarray(image))
        if not self._free and wire:
            self._send(("batch", wire[:]))  # the slots it holds are freed once it is sent
            wire.clear()
        while not self._free:
            self._pump(block=True)
            self._check()
        slot = self._free.pop()
        np.copyto(ring.arrays[slot], image)
        return ("img", seq, t, slot)

    def _end(self) -> None:
        try:
            code = self._proc.wait(30.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            code = self._proc.wait()
        self._conn.close()
        self._sock.close()
        if self._ring is not None:
            self._ring.close()
        with contextlib.suppress(OSError):  # a drive gone: the error below says enough
            if self.path.stat().st_size == 0:
                # the worker never wrote the header (it died, or could not open the
                # file): an empty file is no session, and nothing recorded goes with it
                self.path.unlink(missing_ok=True)
                self._error = (self._error or f"exit code {code}") + "; the empty file was removed"

    # --- plumbing -------------------------------------------------------------------------

    def _open_ring(self, image: np.ndarray) -> _Ring:
        ring = self._ring = _Ring(image.shape, self._slots)
        self._send(("ring", image.shape, self._slots))
        fd = ring.fd
        self._guard(lambda: socket.send_fds(self._sock, [b"r"], [fd]))
        self._free = list(range(self._slots - 1, -1, -1))
        return ring

    def _pump(self, block: bool) -> str | None:
        """Handle one reply of the worker (waiting for it when `block`)."""
        if not block and not self._conn.poll():
            return None
        try:
            msg = self._conn.recv()
        except (EOFError, OSError) as e:
            self._error = self._error or f"the recorder's process ended (exit code {self._exit()})"
            raise RecorderError(f"recording to {self.path} failed: {self._error}") from e
        kind = msg[0]
        if kind == "free":
            self._free.append(msg[1])
        elif kind == "epoch":
            self._epoch = msg[1]
            self._epochs_due -= 1
        elif kind == "error":
            self._error = self._error or msg[1]
        elif kind == "closed":
            _, self.images, self.bytes_images, self.worker_cpu_s = msg
        return str(kind)

    def _exit(self) -> int | None:
        try:
            return self._proc.wait(1.0)
        except subprocess.TimeoutExpired:
            return None

    def _check(self) -> None:
        if self._error is not None:
            raise RecorderError(f"recording to {self.path} failed: {self._error}")

    def _send(self, msg: tuple[Any, ...]) -> None:
        self._guard(lambda: self._conn.send(msg))

    def _guard(self, fn: Any) -> None:
        try:
            fn()
        except (OSError, ValueError) as e:
            self._error = self._error or (
                f"the recorder's process has ended (exit code {self._proc.poll()}): {e}"
            )
            raise RecorderError(f"recording to {self.path} failed: {self._error}") from e


class _Ring:
    """`slots` uint8 frames of one shape in one anonymous file both processes map."""

    def __init__(self, shape: tuple[int, ...], slots: int, fd: int | None = None) -> None:
        self.shape = shape
        self.frame = int(np.prod(shape))
        size = max(1, self.frame * slots)
        if fd is None:
            fd = os.memfd_create("rig-recorder-frames") if hasattr(os, "memfd_create") else -1
            if fd < 0:
                import tempfile

                fd, name = tempfile.mkstemp(prefix="rig-recorder-frames")
                os.unlink(name)
            os.ftruncate(fd, size)
        self.fd = fd
        self.map = mmap.mmap(fd, size)
        self.arrays = [
            np.ndarray(shape, np.uint8, buffer=self.map, offset=i * self.frame)
            for i in range(slots)
        ]

    def fits(self, image: np.ndarray) -> bool:
        return image.shape == self.shape and image.dtype == np.uint8

    def close(self) -> None:
        self.arrays.clear()  # the map cannot close while a view of it lives
        self.map.close()
        os.close(self.fd)


class _Worker:
    """The worker's side: a SessionWriter fed by batches, until told to close or the
    connection ends (then the file is finished with what came). One method a request."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.conn = Connection(os.dup(sock.fileno()))
        self.writer: SessionWriter | None = None
        self.ring: _Ring | None = None
        self.quality = 92
        self.images = self.bytes_images = 0
        self.failed = False
        self.parent = True  # the capture process still listens

    def serve(self) -> None:
        try:
            while True:
                try:
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    msg = ("close",)
                kind = msg[0]
                if kind == "open":
                    _, fds, _, _ = socket.recv_fds(self.sock, 1, 1)
                    _, path, flush_every_s, profile, quality = msg
                    self.open(path, flush_every_s, profile, quality, fds[0])
                elif kind == "meta":
                    self.meta(msg[1], msg[2])
                elif kind == "ring":
                    _, fds, _, _ = socket.recv_fds(self.sock, 1, 1)
                    self.ring = _Ring(tuple(msg[1]), msg[2], fds[0])
                elif kind == "batch":
                    for item in msg[1]:
                        self.write(item)
                else:  # close, or the capture process went away
                    self.close()
                    return
        finally:
            if self.writer is not None:  # the loop broke on something unforeseen
                self.writer.close()  # finish the file

    def send(self, m: tuple[object, ...]) -> None:
        # the capture process may be gone mid-batch: the file is still finished
        if self.parent:
            try:
                self.conn.send(m)
            except OSError:
                self.parent = False

    def fail(self) -> None:
        if not self.failed:
            self.failed = True
            self.send(("error", traceback.format_exc(limit=1).strip().splitlines()[-1]))

    def open(self, path: str, flush_every_s: float, profile: str, quality: int, fd: int) -> None:
        """The session at `path`, opened by the capture process (its descriptor `fd`)."""
        self.quality = quality
        try:
            out = os.fdopen(fd, "wb")
        except Exception:
            os.close(fd)
            self.fail()
            return
        try:
            self.writer = SessionWriter(
                path, flush_every_s=flush_every_s, profile=profile, file=out
            )
        except Exception:
            out.close()
            self.fail()

    def meta(self, name: str, values: dict[str, str]) -> None:
        if self.writer is not None and not self.failed:
            try:
                self.writer.metadata(name, values)
            except Exception:
                self.fail()
        self.send(("epoch", self.writer.epoch_ns if self.writer is not None else 0))

    def write(self, item: tuple[Any, ...]) -> None:
        """One item of a batch: a message, or an image (in a ring slot, freed as soon as
        it is encoded, or sent whole)."""
        image: np.ndarray | None = None
        if item[0] == "img":
            assert self.ring is not None
            image = self.ring.arrays[item[3]]
        elif item[0] == "raw":
            image = item[3]
        try:
            if self.failed or self.writer is None:
                return  # drain so the capture loop never waits forever
            if image is None:
                self.writer.write(item[1], item[2], item[3])
                return
            data = encode_jpeg(image, item[1], self.quality)
            if item[0] == "img":
                self.send(("free", item[3]))
                image = None
            self.writer.write_image(item[2], item[1], data)
            self.images += 1
            self.bytes_images += len(data)
        except Exception:
            self.fail()
        finally:
            if image is not None and item[0] == "img":
                self.send(("free", item[3]))
            image = None  # the ring's map cannot close while a view of it lives

    def close(self) -> None:
        if self.writer is not None:
            w: SessionWriter = self.writer
            self.writer = None  # closed once, whatever close() does
            try:
                w.close()
            except Exception:
                self.fail()
        ru = resource.getrusage(resource.RUSAGE_SELF)
        self.send(("closed", self.images, self.bytes_images, ru.ru_utime + ru.ru_stime))
        if self.ring is not None:
            self.ring.close()


def serve_fd(fd: int) -> None:
    """The worker's entry point: serve on the inherited socket `fd`."""
    _Worker(socket.socket(fileno=fd)).serve()


def open_recorder(
    path: str | Path,
    jpeg_quality: int,
    *,
    flush_every_s: float,
    profile: str,
    in_process: bool,
) -> RecorderProcess | Recorder:
    """The session's recorder: its own process where asked and the platform allows,
    else a thread of this one (both take metadata before the first message)."""
    if in_process and RecorderProcess.available():
        return RecorderProcess(path, jpeg_quality, flush_every_s=flush_every_s, profile=profile)
    writer = SessionWriter(path, flush_every_s=flush_every_s, profile=profile)
    return Recorder(writer, jpeg_quality)
