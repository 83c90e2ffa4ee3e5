"""A live camera through OpenCV's VideoCapture (V4L2 on Linux).

Opened by index (`opencv://0`) or device path (`opencv:///dev/video0`). What it
does on open, each step reported in `controls` because V4L2 drivers accept,
ignore or clamp settings silently:

- asks for width×height (twice the width for a ZED side-by-side stream) and
  fps, reads them back, and refuses a different frame size (the intrinsics and
  every label depend on it); an fps read-back that differs is only noted,
  since many drivers report nominal rates;
- CAP_PROP_BUFFERSIZE = 1 so read() returns the newest frame, not one queued
  a few periods ago (the default V4L2 queue is 4 buffers deep);
- tries to switch off auto-exposure (CAP_PROP_AUTO_EXPOSURE: 1 is V4L2's
  "manual"; 0.25 is the same through OpenCV's older mapping) and set the
  exposure to `exposure_ms` (V4L2 exposure_absolute counts 100 µs), and to
  switch off auto white balance: both would swing between white and UV frames.
  On the ZED neither is reachable through OpenCV (it needs a vendor UVC
  extension unit), and `controls` then says "not supported".

Timestamps: CAP_PROP_POS_MSEC is the V4L2 buffer timestamp on CLOCK_MONOTONIC
(comparable with time.monotonic()), in ms. When the backend returns 0, or a
value that is obviously not on the monotonic clock (more than `max_skew_s`
from clock.now()), the frame is stamped with clock.now() after read() and
`t_source` says "clock". Either way the stamp is turned into the start of
exposure with `rig.camera.frame.exposure_start` (see its assumption).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rig.camera.frame import CameraGeometry, CapturedFrame, as_bgr, exposure_start, left_eye
from rig.clock import Clock
from rig.config import CameraConfig
from rig.devices import DeviceError


class OpenCvCamera(CameraGeometry):
    def __init__(
        self,
        url: str,
        source: int | str,
        cfg: CameraConfig,
        clock: Clock,
        *,
        api: int | None = None,
        stamp: str = "eof",
        fourcc: str | None = None,
        max_skew_s: float = 5.0,
        capture_factory: Callable[..., Any] | None = None,
    ) -> None:
        import cv2

        self._init_geometry(url, cfg)
        self.stamp = stamp
        self.max_skew_s = max_skew_s
        self.controls: dict[str, str] = {}
        self._clock = clock
        self._seq = 0
        factory = capture_factory or cv2.VideoCapture
        self._cap = factory(source, cv2.CAP_ANY if api is None else api)
        if not self._cap.isOpened():
            raise DeviceError(f"camera {url}: cannot open {source!r} (no such device, or busy)")
        try:
            self._configure(cv2, cfg, fourcc)
        except BaseException:
            self._cap.release()
            raise

    def _configure(self, cv2: Any, cfg: CameraConfig, fourcc: str | None) -> None:
        cap = self._cap
        want_w = cfg.width * (2 if self.zed else 1)
        if fourcc:
            self._try("fourcc", cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, want_w)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
        cap.set(cv2.CAP_PROP_FPS, cfg.fps)
        got_w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        got_h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if (got_w, got_h) != (want_w, cfg.height):
            zed = " (ZED side by side: twice camera.width)" if self.zed else ""
            raise DeviceError(
                f"camera {self.url}: asked for {want_w}x{cfg.height}{zed}, the driver gives "
                f"{got_w}x{got_h}; set camera.width/height to a mode the camera has"
            )
        got_fps = cap.get(cv2.CAP_PROP_FPS)
        self.controls["size"] = f"{got_w}x{got_h}"
        self.controls["fps"] = (
            f"{got_fps:g}"
            if abs(got_fps - cfg.fps) < 0.01
            else f"asked {cfg.fps:g}, reads {got_fps:g}"
        )
        self._try("buffersize", cv2.CAP_PROP_BUFFERSIZE, 1)
        ae = self._try("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 1)
        if ae.startswith("not"):
            ae = self._try("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)
        if not ae.startswith("not"):
            self._try("exposure", cv2.CAP_PROP_EXPOSURE, cfg.exposure_ms * 10.0)
        self._try("auto_wb", cv2.CAP_PROP_AUTO_WB, 0)

    def _try(self, name: str, prop: int, value: float) -> str:
        """Set a property and say what happened: a False from set() or a read-back
        of -1/0-when-nonzero-asked means the backend has no such control."""
        ok = bool(self._cap.set(prop, value))
        back = self._cap.get(prop)
        if not ok:
            result = "not supported by this camera/backend"
        elif back == value:
            result = f"set {value:g}"
        else:
            result = f"set {value:g}, reads back {back:g}"
        self.controls[name] = result
        return result

    def read(self) -> CapturedFrame:
        import cv2

        ok, image = self._cap.read()
        now = self._clock.now()
        if not ok or image is None:
            raise DeviceError(f"camera {self.url}: no frame (unplugged, or the stream stopped)")
        pos_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        ts = pos_ms / 1000.0
        if pos_ms > 0 and abs(ts - now) <= self.max_skew_s:
            source, raw = "buffer", ts
        else:
            source, raw = "clock", now
        try:
            image = as_bgr(image)
            if self.zed:
                image = left_eye(image, self.width)
        except ValueError as e:
            raise DeviceError(f"camera {self.url}: {e}") from e
        if image.shape[:2] != (self.height, self.width):
            raise DeviceError(
                f"camera {self.url}: frame is {image.shape[1]}x{image.shape[0]}, "
                f"expected {self.width}x{self.height}"
            )
        t = exposure_start(raw, self.exposure_s, self.readout_s, self.stamp)
        frame = CapturedFrame(
            seq=self._seq,
            t=t,
            exposure_s=self.exposure_s,
            readout_s=self.readout_s,
            image=image,
            t_source=source,
            t_raw=raw,
        )
        self._seq += 1
        return frame

    def close(self) -> None:
        self._cap.release()
