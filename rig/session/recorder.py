"""Records off the capture path: a thread encodes JPEGs and writes the MCAP,
fed by a bounded queue. Every frame is recorded; when the disk is slower than
the camera the queue fills and the capture loop waits rather than drops.

The recorder thread is woken by images (one a frame), by a queue half full and by
close, not by every small message: the few state messages of a frame are written in
one go with its image, instead of each handing the GIL to the recorder thread and
back. A message never waits longer than `linger_s` to be written."""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from rig.session.writer import SessionWriter

_STOP = object()


class RecorderError(RuntimeError):
    pass


class Handoff:
    """The bounded queue between the capture loop and a recording thread: `put`
    waits while `depth` items are queued; the taker is woken by `wake`, by a queue
    half full, or after `linger_s`."""

    def __init__(self, depth: int = 32, linger_s: float = 0.05) -> None:
        self.depth = depth
        self.linger_s = linger_s
        self.items: deque[Any] = deque()
        self._cond = threading.Condition()

    def put(self, item: Any, wake: bool) -> None:
        with self._cond:
            while len(self.items) >= self.depth:
                self._cond.notify_all()
                self._cond.wait()
            self.items.append(item)
            if wake or 2 * len(self.items) >= self.depth:
                self._cond.notify_all()

    def take(self) -> list[Any]:
        """Everything queued, waiting for a wake-up (or linger_s) when nothing is."""
        with self._cond:
            while not self.items:
                self._cond.wait(self.linger_s)
            batch = list(self.items)
            self.items.clear()
            self._cond.notify_all()  # a producer may be waiting for room
        return batch


class Recorder:
    def __init__(
        self,
        writer: SessionWriter,
        jpeg_quality: int = 92,
        depth: int = 32,
        linger_s: float = 0.05,
    ) -> None:
        self.writer = writer
        self.jpeg_quality = jpeg_quality
        self._queue = Handoff(depth, linger_s)
        self._error: BaseException | None = None
        self.images = 0
        self.bytes_images = 0
        self._thread = threading.Thread(target=self._run, name="rig-recorder", daemon=True)
        self._thread.start()

    def _check(self) -> None:
        if self._error is not None:
            raise RecorderError(
                f"recording to {self.writer.path} failed: {self._error}"
            ) from self._error

    @property
    def _items(self) -> deque[Any]:
        return self._queue.items

    def _put(self, item: Any, wake: bool) -> None:
        self._queue.put(item, wake)

    def metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """A metadata record: before the first message (it may set the epoch)."""
        self.writer.metadata(name, values)

    @property
    def epoch_ns(self) -> int:
        return self.writer.epoch_ns

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        self._check()
        self._put(("msg", topic, t, dict(data)), wake=False)

    def image(self, seq: int, t: float, image: np.ndarray) -> None:
        self._check()
        self._put(("img", seq, t, image), wake=True)

    def _run(self) -> None:
        while True:
            for item in self._queue.take():
                if item is _STOP:
                    return
                if self._error is not None:
                    continue  # drain so the producer never blocks forever
                try:
                    self._write(item)
                except BaseException as e:
                    self._error = e

    def _write(self, item: Any) -> None:
        if item[0] == "msg":
            _, topic, t, data = item
            self.writer.write(topic, t, data)
            return
        _, seq, t, img = item
        data = encode_jpeg(img, seq, self.jpeg_quality)
        self.writer.write_image(t, seq, data)
        self.images += 1
        self.bytes_images += len(data)

    def close(self) -> None:
        """Drain everything queued, then finish the file (always, even after an error)."""
        self._put(_STOP, wake=True)
        self._thread.join()
        try:
            self.writer.close()
        finally:
            self._check()


def encode_jpeg(image: np.ndarray, seq: int, quality: int) -> bytes:
    """A frame as the session's JPEG (the same encoder and settings in the thread and
    the process recorder, so both record the same bytes)."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RecorderError(f"JPEG encoding of frame {seq} failed")
    return buf.tobytes()
