"""Records off the capture path: a thread encodes JPEGs and writes the MCAP,
fed by a bounded queue. Every frame is recorded; when the disk is slower than
the camera the queue fills and the capture loop waits rather than drops."""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np

from rig.session.writer import SessionWriter

_STOP = object()


class RecorderError(RuntimeError):
    pass


class Recorder:
    def __init__(self, writer: SessionWriter, jpeg_quality: int = 92, depth: int = 32) -> None:
        self.writer = writer
        self.jpeg_quality = jpeg_quality
        self._q: queue.Queue[Any] = queue.Queue(maxsize=depth)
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

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        self._check()
        self._q.put(("msg", topic, t, dict(data)))

    def image(self, seq: int, t: float, image: np.ndarray) -> None:
        self._check()
        self._q.put(("img", seq, t, image))

    def _run(self) -> None:
        params = [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        while True:
            item = self._q.get()
            if item is _STOP:
                return
            if self._error is not None:
                continue  # drain so the producer never blocks forever
            try:
                if item[0] == "msg":
                    _, topic, t, data = item
                    self.writer.write(topic, t, data)
                else:
                    _, seq, t, img = item
                    ok, buf = cv2.imencode(".jpg", img, params)
                    if not ok:
                        raise RecorderError(f"JPEG encoding of frame {seq} failed")
                    data = buf.tobytes()
                    self.writer.write_image(t, seq, data)
                    self.images += 1
                    self.bytes_images += len(data)
            except BaseException as e:
                self._error = e

    def close(self) -> None:
        """Drain everything queued, then finish the file (always, even after an error)."""
        self._q.put(_STOP)
        self._thread.join()
        try:
            self.writer.close()
        finally:
            self._check()
