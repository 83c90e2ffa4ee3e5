"""Live view of a running sweep, served to Foxglove over its WebSocket protocol.

The capture loop never waits for a viewer: everything the sweep records is also
offered here without blocking (a bounded queue; what does not fit is dropped and
counted), and a thread of its own encodes and sends it with the `foxglove-sdk`
package (an optional extra, imported only when the live view is asked for).
Frames are never dropped from the session: the recorder gets every one first.

Served: every session channel as it is recorded (same topics, schemas and log
times as the file), images decimated to at most `max_fps` (re-encoded smaller for
the link), the light schedule (`/live/schedule`: each frame's light label and the
light it was scheduled for) and a live coverage image (`/live/coverage`: the arena
cells the robot has visited, green, and the one it is in, white).
"""

from __future__ import annotations

import base64
import json
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rig.session import channels
from rig.sweep.motion import CoverageGrid
from rig.sweep.record import Sink

SCHEDULE = "/live/schedule"
COVERAGE = "/live/coverage"
INSTALL_HINT = (
    "the live view needs the foxglove-sdk package: pip install 'rig[live]' "
    "(or pip install foxglove-sdk)"
)

_SCHEDULE_SCHEMA = {
    "title": "rig.LiveSchedule",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t": {"type": "number"},
        "light": {"type": "string"},
        "scheduled": {"type": "string"},
    },
}


class LiveError(RuntimeError):
    pass


@dataclass
class LiveStats:
    sent: int = 0
    dropped: int = 0  # the queue was full: the viewer side was behind
    decimated: int = 0  # images skipped to keep the live image rate under max_fps
    errors: int = 0

    def line(self) -> str:
        return (
            f"live view: sent {self.sent}, dropped {self.dropped} (viewer behind), "
            f"images decimated {self.decimated}"
            + (f", send errors {self.errors}" if self.errors else "")
        )


class LiveView:
    """A Foxglove WebSocket server fed from the sweep. `start()` binds the port and
    advertises every channel; `tee(recorder, ...)` gives the sink the sweep writes to."""

    def __init__(
        self,
        port: int = 8765,
        host: str = "127.0.0.1",
        max_fps: float = 10.0,
        depth: int = 256,
        image_width: int = 640,
        jpeg_quality: int = 70,
        every_n_frames: int = 1,
    ) -> None:
        self.port = port
        self.host = host
        self.min_image_dt = 1.0 / max_fps if max_fps > 0 else 0.0
        self.image_width = image_width
        self.jpeg_quality = jpeg_quality
        self.every_n_frames = max(1, every_n_frames)
        self.stats = LiveStats()
        self._q: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._last_image_t: float | None = None
        self._epoch_ns = 0
        self._grid: CoverageGrid | None = None
        self._cell: tuple[int, int] | None = None
        self._channels: dict[str, Any] = {}
        self._server: Any = None
        self._ctx: Any = None
        self._thread: threading.Thread | None = None

    # --- set-up (before the sweep) --------------------------------------------------------

    def start(self) -> int:
        """Start the server; returns the port it listens on."""
        try:
            import foxglove
        except ImportError:
            raise LiveError(INSTALL_HINT) from None
        # ours alone: nothing else logs to this server (kept: channels die with their context)
        ctx = self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="rig sweep", host=self.host, port=self.port, context=ctx
            )
        except Exception as e:  # the SDK raises its own error types for a busy port
            raise LiveError(f"live view: cannot listen on {self.host}:{self.port}: {e}") from None
        topics: dict[str, tuple[str, dict[str, Any]]] = dict(channels.SCHEMAS)
        topics[SCHEDULE] = ("rig.LiveSchedule", _SCHEDULE_SCHEMA)
        topics[COVERAGE] = ("foxglove.CompressedImage", channels.COMPRESSED_IMAGE_SCHEMA)
        for topic, (name, schema) in topics.items():
            self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                ),
                message_encoding="json",
                context=ctx,
            )
        self.port = int(self._server.port)
        self._thread = threading.Thread(target=self._run, name="rig-live", daemon=True)
        self._thread.start()
        return self.port

    def tee(self, recorder: Sink, epoch_ns: int, grid: CoverageGrid | None = None) -> Sink:
        """The sink for the sweep: every message to the recorder first, then offered here.
        epoch_ns: the session's (live log times equal the file's); grid: the coverage
        grid's geometry (a copy is kept; the sweep's own is never read from here)."""
        self._epoch_ns = epoch_ns
        if grid is not None:
            self._grid = CoverageGrid(
                grid.x0,
                grid.y0,
                grid.x0 + grid.nx * grid.cell,
                grid.y0 + grid.ny * grid.cell,
                grid.cell,
            )
        return _Tee(recorder, self)

    # --- the capture side: never blocks ---------------------------------------------------

    def _offer(self, item: tuple[Any, ...]) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        self._offer(("msg", topic, t, dict(data)))

    def image(self, seq: int, t: float, image: np.ndarray) -> None:
        if self._last_image_t is not None and t - self._last_image_t < self.min_image_dt - 1e-9:
            self.stats.decimated += 1
            return
        self._last_image_t = t
        self._offer(("img", seq, t, image))

    # --- the live thread ------------------------------------------------------------------

    def _ns(self, t: float) -> int:
        return max(0, self._epoch_ns + round(t * 1e9))

    def _send(self, topic: str, ns: int, msg: Mapping[str, Any]) -> None:
        self._channels[topic].log(json.dumps(msg, separators=(",", ":")).encode(), log_time=ns)
        self.stats.sent += 1

    def _image_msg(self, ns: int, img: np.ndarray, fmt: str = "jpeg") -> dict[str, Any]:
        if fmt == "png":
            ok, buf = cv2.imencode(".png", img)
        else:
            h, w = img.shape[:2]
            if w > self.image_width:
                img = cv2.resize(img, (self.image_width, round(h * self.image_width / w)))
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise LiveError("image encoding failed")
        return {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "frame_id": "camera",
            "data": base64.b64encode(buf.tobytes()).decode("ascii"),
            "format": fmt,
        }

    def _handle(self, item: tuple[Any, ...]) -> None:
        if item[0] == "img":
            _, seq, t, img = item
            msg = self._image_msg(self._ns(t), img)
            msg["seq"] = seq
            self._send(channels.IMAGE, self._ns(t), msg)
            return
        _, topic, t, data = item
        ns = self._ns(t)
        self._send(topic, ns, data)
        if topic == channels.FRAME:
            from rig.lighting.schedule import scheduled_light

            seq = int(data.get("seq", 0))
            scheduled = scheduled_light(seq, self.every_n_frames).value
            self._send(
                SCHEDULE,
                ns,
                {"seq": seq, "t": t, "light": data.get("light", ""), "scheduled": scheduled},
            )
        elif topic == channels.ROBOT and self._grid is not None:
            x, y = data.get("x_mm"), data.get("y_mm")
            if isinstance(x, int | float) and isinstance(y, int | float):
                g = self._grid
                before = len(g.seen)
                g.visit(float(x), float(y))
                i = min(g.nx - 1, max(0, int((x - g.x0) / g.cell)))
                j = min(g.ny - 1, max(0, int((y - g.y0) / g.cell)))
                if len(g.seen) != before or (i, j) != self._cell:
                    self._cell = (i, j)
                    self._send(COVERAGE, ns, self._image_msg(ns, self._coverage_image(), "png"))

    def _coverage_image(self, px: int = 16) -> np.ndarray:
        g = self._grid
        assert g is not None
        img = np.full((g.ny * px, g.nx * px, 3), 40, np.uint8)
        for i, j in g.seen:
            img[j * px : (j + 1) * px - 1, i * px : (i + 1) * px - 1] = (60, 170, 60)
        if self._cell is not None:
            i, j = self._cell
            img[j * px : (j + 1) * px - 1, i * px : (i + 1) * px - 1] = (255, 255, 255)
        return img

    def _run(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                self._handle(item)
            except Exception:  # a viewer problem never reaches the sweep
                self.stats.errors += 1
            finally:
                self._q.task_done()

    def drain(self) -> None:
        """Wait until everything offered so far has been handed to the server."""
        if self._thread is not None:
            self._q.join()

    def close(self, grace_s: float = 0.5) -> None:
        """Send what is queued, give the server `grace_s` to put it on the wire, stop."""
        if self._thread is not None:
            self._q.put(None)  # blocking here is fine: the sweep is over
            self._thread.join(timeout=10.0)
            self._thread = None
            time.sleep(grace_s)
        if self._server is not None:
            self._server.stop()
            self._server = None


class _Tee:
    def __init__(self, recorder: Sink, live: LiveView) -> None:
        self.recorder = recorder
        self.live = live

    def message(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        self.recorder.message(topic, t, data)
        try:
            self.live.message(topic, t, data)
        except Exception:
            self.live.stats.errors += 1

    def image(self, seq: int, t: float, image: np.ndarray) -> None:
        self.recorder.image(seq, t, image)
        try:
            self.live.image(seq, t, image)
        except Exception:
            self.live.stats.errors += 1


__all__ = ["COVERAGE", "INSTALL_HINT", "SCHEDULE", "LiveError", "LiveStats", "LiveView", "Sink"]
