"""A camera that plays back a video file or a sequence of images, for tests and
replays. Frames are stamped from a fixed rate, `t = start + seq / fps` (the
start of exposure of frame `seq`), never from the file's own clock, so a replay
is identical run to run. `start` defaults to clock.now() at open.

Sources: a video file OpenCV can decode (`file:///data/run.mp4`), a directory
(every .png/.jpg/.jpeg/.bmp/.tif/.tiff in it, sorted by name) or a glob
(`file:///data/frames/*.png`). With `pace=True` read() sleeps on the clock until
each frame's time, like a live camera (instant on a SimClock). With `loop=True`
the source restarts at its end; otherwise read() raises EndOfStream. `drop`
(sequence numbers) and `drop_every=K` lose frames on purpose: their number and
time pass with no frame delivered, as when a camera misses a buffer.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path
from typing import Any

import numpy as np

from rig.camera.frame import CameraGeometry, CapturedFrame, as_bgr, left_eye
from rig.clock import Clock
from rig.config import CameraConfig
from rig.devices import DeviceError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class EndOfStream(DeviceError):
    """The file or sequence has no more frames."""


class FileCamera(CameraGeometry):
    def __init__(
        self,
        url: str,
        path: str,
        cfg: CameraConfig,
        clock: Clock,
        *,
        pace: bool = False,
        loop: bool = False,
        start: float | None = None,
        drop: frozenset[int] = frozenset(),
        drop_every: int = 0,
        uv: str | None = None,
        led_latency_s: float = 0.0,
        led_jitter_s: float = 0.0,
    ) -> None:
        self._init_geometry(url, cfg)
        # frames to lose on purpose, as a camera that misses a buffer does: their
        # sequence number and time pass without a frame (tests of drop counting)
        self.drop = drop
        self.drop_every = drop_every
        self.pace = pace
        self.loop = loop
        self._clock = clock
        self._start = clock.now() if start is None else start
        self._seq = 0
        self._index = 0  # position inside the source (differs from seq when looping)
        self._files: list[str] | None = None
        self._cap: Any = None
        self._path = path
        if any(ch in path for ch in "*?["):
            self._files = sorted(glob.glob(path))
            if not self._files:
                raise DeviceError(f"camera {url}: no files match {path}")
        elif os.path.isdir(path):
            self._files = sorted(
                str(p) for p in Path(path).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
            )
            if not self._files:
                raise DeviceError(
                    f"camera {url}: no images ({', '.join(IMAGE_SUFFIXES)}) in {path}"
                )
        elif os.path.isfile(path):
            self._open_video()
        else:
            raise DeviceError(f"camera {url}: {path} does not exist")
        # `uv`: the same scene under UV light, frame for frame; the frame delivered is
        # blended row by row from both by the emulated LEDs (watch_lights)
        self._uv_files: list[str] | None = None
        self.leds: Any = None
        self._led = (led_latency_s, led_jitter_s)
        if uv is not None:
            self._uv_files = sorted(glob.glob(uv))
            if self._files is None or len(self._uv_files) != len(self._files):
                raise DeviceError(
                    f"camera {url}: uv={uv} must match as many images as the main sequence "
                    f"({len(self._files or [])}), got {len(self._uv_files)}"
                )

    def watch_lights(self, lights: Any) -> bool:
        """See the emulated LEDs on the fake hub behind `lights` (see
        rig.lighting.emulated_leds); False when there are none or no `uv` images."""
        if self._uv_files is None:
            return False
        from rig.lighting.emulated_leds import EmulatedLeds

        leds = EmulatedLeds(self._clock, 1, 2, *self._led)
        if not leds.attach(lights):
            return False
        self.leds = leds
        return True

    def _lit(self, image: np.ndarray, t: float) -> np.ndarray:
        """The frame as the emulated LEDs lit it through the rolling shutter."""
        import cv2

        assert self._uv_files is not None
        if self.leds is None:
            return image
        weights = self.leds.row_weights(t, self.exposure_s, self.readout_s, image.shape[0])
        whole = [lt for lt, w in weights.items() if np.all(w >= 1 - 1e-9)]
        if whole and whole[0].value == "white":
            return image  # one light throughout: no blending (the common case)
        uv = cv2.imread(self._uv_files[self._index - 1], cv2.IMREAD_COLOR)
        if uv is None or uv.shape != image.shape:
            raise DeviceError(f"camera {self.url}: cannot read the UV image for frame {self._seq}")
        if whole and whole[0].value == "uv":
            return uv
        out = np.zeros(image.shape, np.float32)
        for light, w in weights.items():
            src = uv if light.value == "uv" else image
            gain = 0.05 if light.value == "off" else 1.0
            out += src.astype(np.float32) * (gain * w)[:, None, None]
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def _open_video(self) -> None:
        import cv2

        self._cap = cv2.VideoCapture(self._path)
        if not self._cap.isOpened():
            raise DeviceError(f"camera {self.url}: OpenCV cannot decode {self._path}")

    def _next_image(self) -> np.ndarray | None:
        import cv2

        if self._files is not None:
            if self._index >= len(self._files):
                return None
            name = self._files[self._index]
            image = cv2.imread(name, cv2.IMREAD_UNCHANGED)
            if image is None:
                raise DeviceError(f"camera {self.url}: cannot read image {name}")
            return image
        ok, image = self._cap.read()
        return image if ok else None

    def _dropped(self, seq: int) -> bool:
        return seq in self.drop or (self.drop_every > 0 and seq % self.drop_every == 0 and seq > 0)

    def read(self) -> CapturedFrame:
        while self._dropped(self._seq):
            self._seq += 1
            if self._next_image() is not None:
                self._index += 1
        image = self._next_image()
        if image is None and self.loop and self._index > 0:
            self._rewind()
            image = self._next_image()
        if image is None:
            raise EndOfStream(f"camera {self.url}: end of {self._path} after {self._seq} frames")
        self._index += 1
        try:
            image = as_bgr(image)
            if self.zed:
                image = left_eye(image, self.width)
        except ValueError as e:
            raise DeviceError(f"camera {self.url}: frame {self._seq}: {e}") from e
        if image.shape[:2] != (self.height, self.width):
            raise DeviceError(
                f"camera {self.url}: frame {self._seq} is {image.shape[1]}x{image.shape[0]}, "
                f"camera config says {self.width}x{self.height}"
            )
        t = self._start + self._seq / self.fps
        if self.pace:
            # A live camera delivers a frame once it is read out.
            self._clock.sleep(t + self.exposure_s + self.readout_s - self._clock.now())
        if self._uv_files is not None:
            image = self._lit(image, t)
        frame = CapturedFrame(
            seq=self._seq,
            t=t,
            exposure_s=self.exposure_s,
            readout_s=self.readout_s,
            image=np.ascontiguousarray(image),
            t_source="fps",
            t_raw=t,
        )
        self._seq += 1
        return frame

    def _rewind(self) -> None:
        self._index = 0
        if self._cap is not None:
            self._cap.release()
            self._open_video()

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
