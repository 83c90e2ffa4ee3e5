"""The emulated rig's camera, driver side: `twin://HOST:PORT` (from `rig emulate`).

It connects to the twin world's server, says how the camera is configured
(size, fps, intrinsics, exposure, readout) and receives the frames the
server's sensor renders of the twin world in real time (rig.twin.sensor),
stamped with the start of their exposure on CLOCK_MONOTONIC, from the first
read on (OpenCV's V4L2 backend, too, starts the stream at its first grab). A reader thread
holds the BUFFERS newest frames, as a V4L2 driver set to few buffers does; a
reader slower than that loses the oldest (`dropped`, and a gap in `seq`).
`watch_lights` forwards each change of the fake hub's port power to the
server, whose emulated LEDs light the scene with their latency and jitter.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import numpy as np

from rig.camera.frame import CameraGeometry, CapturedFrame
from rig.clock import Clock
from rig.config import CameraConfig
from rig.devices import DeviceError, DeviceTimeout, Light
from rig.twin.bus import TwinLink

BUFFERS = 4
READ_TIMEOUT_S = 2.0
OPEN_TIMEOUT_S = 20.0  # the sensor builds its scene and warms its renderer up


class TwinCamera(CameraGeometry):
    def __init__(self, url: str, cfg: CameraConfig, clock: Clock) -> None:
        self._init_geometry(url, cfg)
        self._clock = clock
        self.leds: Any = None
        self._link = TwinLink(url.split("?", 1)[0])
        i = cfg.intrinsics()
        spec = {
            "op": "camera",
            "width": cfg.width,
            "height": cfg.height,
            "fps": cfg.fps,
            "fx": i.fx,
            "fy": i.fy,
            "cx": i.cx,
            "cy": i.cy,
            "exposure_s": self.exposure_s,
            "readout_s": self.readout_s,
        }
        self._link.settimeout(OPEN_TIMEOUT_S)
        try:
            self._link.ask(spec)
        except BaseException:
            self._link.close()
            raise
        self._link.settimeout(None)
        self.dropped = 0
        self.delivered = 0
        self._queue: deque[CapturedFrame] = deque()
        self._ready = threading.Condition()
        self._error: DeviceError | None = None
        self._closed = False
        self._streaming = False
        self._thread = threading.Thread(target=self._receive, name="twin-camera", daemon=True)

    def watch_lights(self, lights: Any) -> bool:
        """Forward the fake hub's port power behind `lights` to the sensor; False when
        there is none (the scene is then lit by the room, white)."""
        from rig.lighting.emulated_leds import EmulatedLeds

        leds = EmulatedLeds(self._clock, 1, 2, 0.0)
        leds.on_power = self._power
        if not leds.attach(lights):
            return False
        self.leds = leds
        return True

    def _power(self, t: float, light: Light) -> None:
        try:
            self._link.send({"op": "light", "t": t, "light": light.value})
        except DeviceError as e:
            with self._ready:
                self._error = self._error or e
                self._ready.notify_all()

    def _receive(self) -> None:
        try:
            while True:
                header, payload = self._link.receive()
                h, w = int(header["height"]), int(header["width"])
                image = np.frombuffer(payload, np.uint8).reshape(h, w, 3)
                t = float(header["t"])
                frame = CapturedFrame(
                    seq=int(header["seq"]),
                    t=t,
                    exposure_s=self.exposure_s,
                    readout_s=self.readout_s,
                    image=image,
                    t_source="fps",
                    t_raw=t,
                )
                with self._ready:
                    if len(self._queue) == BUFFERS:
                        self._queue.popleft()  # nobody took it in time
                        self.dropped += 1
                    self._queue.append(frame)
                    self._ready.notify_all()
        except (DeviceError, KeyError, ValueError) as e:
            with self._ready:
                if not self._closed:
                    self._error = self._error or DeviceError(str(e))
                self._ready.notify_all()

    def read(self) -> CapturedFrame:
        if not self._streaming and not self._closed:
            self._streaming = True
            self._link.send({"op": "stream"})
            self._thread.start()
        deadline = time.monotonic() + READ_TIMEOUT_S
        with self._ready:
            while not self._queue:
                if self._error is not None:
                    raise self._error
                if self._closed:
                    raise DeviceError(f"camera {self.url}: closed")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DeviceTimeout(f"camera {self.url}: no frame within {READ_TIMEOUT_S:g} s")
                self._ready.wait(left)
            self.delivered += 1
            return self._queue.popleft()

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify_all()
        self._link.close()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
