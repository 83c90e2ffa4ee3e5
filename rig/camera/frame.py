"""Frames as the camera drivers deliver them, and the two pieces of frame
arithmetic every source shares: when exposure started, and the ZED crop.

Timing model (rolling shutter, as in rig.devices.Frame): row r starts exposing at
t + r·readout/H and is read out `exposure` later, so the frame is complete at
t + exposure + readout. A capture timestamp marks one of these instants:

    "eof"  the frame was complete (end of readout of the last row)   t = ts - exposure - readout
    "sor"  start of readout (the first row's data left the sensor)   t = ts - exposure
    "soe"  start of exposure of the first row                        t = ts

Default "eof", an assumption (nothing public measures this for the ZED-Mini):
uvcvideo stamps V4L2 buffers on CLOCK_MONOTONIC, from the camera's UVC
presentation time when the camera sends one (that means start of capture,
"soe"), otherwise when the frame's first packet arrives. We assume the ZED
combines both eyes into one side-by-side frame before streaming it, so its first
packet cannot leave before the end of readout, which makes "eof" the nearest of
the three. Unverified: a light switch at a known time shows the real offset
(the step in the row brightness profile of the frame it splits), so measure it
once on the rig and set `?stamp=` in the camera URL.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.config import CameraConfig
from rig.devices import Frame, Intrinsics

STAMPS = ("eof", "sor", "soe")


@dataclass(frozen=True)
class CapturedFrame(Frame):
    """A Frame plus where its time came from.

    t_source: "buffer" (the driver's buffer timestamp, CAP_PROP_POS_MSEC),
              "clock" (the backend gave none, or one not on the monotonic clock:
              clock.now() right after read() returned, so t is late by the
              transfer and decode time), or "fps" (a file or image sequence:
              start + seq / fps).
    t_raw:    the timestamp before the exposure/readout correction, seconds.
    """

    t_source: str = "buffer"
    t_raw: float = 0.0


def exposure_start(t_stamp: float, exposure_s: float, readout_s: float, stamp: str) -> float:
    if stamp == "eof":
        return t_stamp - exposure_s - readout_s
    if stamp == "sor":
        return t_stamp - exposure_s
    if stamp == "soe":
        return t_stamp
    raise ValueError(f"stamp {stamp!r} is not one of {', '.join(STAMPS)}")


def left_eye(image: np.ndarray, eye_width: int) -> np.ndarray:
    """The ZED's UVC stream is side by side, left eye first, width doubled
    (HD720 = 2560×720): keep the left half. A view, not a copy."""
    if image.shape[1] != 2 * eye_width:
        raise ValueError(
            f"side-by-side frame is {image.shape[1]} px wide, expected 2 × {eye_width}"
        )
    return image[:, :eye_width]


def as_bgr(image: np.ndarray) -> np.ndarray:
    """Gray or BGRA to BGR uint8 (Frame.image is always H×W×3 uint8)."""
    import cv2

    if image.dtype != np.uint8:
        raise ValueError(f"frame has dtype {image.dtype}, expected uint8")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise ValueError(f"frame has shape {image.shape}, expected H×W, H×W×3 or H×W×4")


class CameraGeometry:
    """The Camera protocol's fixed attributes, read from the config once for every
    camera source."""

    url: str
    width: int
    height: int
    fps: float
    intrinsics: Intrinsics
    zed: bool
    exposure_s: float
    readout_s: float

    def _init_geometry(self, url: str, cfg: CameraConfig) -> None:
        self.url = url
        self.width = cfg.width
        self.height = cfg.height
        self.fps = cfg.fps
        self.intrinsics = cfg.intrinsics()
        self.zed = cfg.zed_left_eye
        self.exposure_s = cfg.exposure_ms / 1000.0
        self.readout_s = cfg.readout_ms / 1000.0
