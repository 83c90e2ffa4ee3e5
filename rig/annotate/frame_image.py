"""One stored frame's image, decoded on demand and each way at most once.

A worker needs a frame at a few sizes: a DCT-scaled decode for the searches (libjpeg
decodes 1/2, 1/4 or 1/8 of the size by skipping most of the inverse DCT and the
chroma upsampling: about a third of a full decode's time at 1/4 on this kind of
machine) and full resolution only in the regions a refinement looks at (the marker
neighbourhoods, the box edges). `FrameImage` hands both out and caches them, so a
stage that asks again for what another already decoded gets it for free, and the
base64 of the session is undone once.

`region` crops a full-resolution decode, itself made once: OpenCV cannot decode part
of a JPEG. A cropped decoder (libjpeg-turbo's partial decompression) can take its
place behind the same method without any caller changing.
"""

from __future__ import annotations

import base64
import binascii
from typing import Protocol

import cv2
import numpy as np

_FLAGS = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


class LazyImage(Protocol):
    """What a stage that wants a frame at some size takes (boxes, markers): FrameImage,
    or a test's stand-in built from an array."""

    width: int
    height: int

    def reduced(self, k: int) -> np.ndarray | None: ...

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray | None: ...


class FrameImage:
    """The image of one frame from its stored payload (base64 JPEG or PNG, as in the
    session). `width`/`height`: its full size as the session says, used to clip regions
    before anything is decoded."""

    def __init__(self, payload: bytes | str, width: int, height: int) -> None:
        self._payload: bytes | str | None = payload
        self._data: np.ndarray | None = None
        self._bad = False
        self.width = width
        self.height = height
        self._reduced: dict[int, np.ndarray | None] = {}
        self.decodes = 0  # JPEG decodes done so far (each size once at most)

    def _bytes(self) -> np.ndarray | None:
        if self._data is None and not self._bad:
            try:
                raw = base64.b64decode(self._payload or b"")
            except (ValueError, TypeError, binascii.Error):
                raw = b""
            self._payload = None  # the decoded bytes replace it
            self._bad = len(raw) == 0
            self._data = np.frombuffer(raw, np.uint8)
        return None if self._bad else self._data

    def reduced(self, k: int) -> np.ndarray | None:
        """The frame decoded at 1/k of its size (k in 1, 2, 4, 8; BGR uint8, each side
        ceil(side / k)), or None when the payload is not an image."""
        if k not in _FLAGS:
            raise ValueError(f"reduction {k} is not one of {sorted(_FLAGS)}")
        if k not in self._reduced:
            data = self._bytes()
            img = None
            if data is not None:
                self.decodes += 1
                img = cv2.imdecode(data, _FLAGS[k])
            self._reduced[k] = img
        return self._reduced[k]

    def full(self) -> np.ndarray | None:
        return self.reduced(1)

    def region(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray | None:
        """Full-resolution pixels [y0:y1, x0:x1], clipped to the frame (a view: do not
        write to it), or None when the payload is not an image."""
        img = self.full()
        if img is None:
            return None
        h, w = img.shape[:2]
        x0, x1 = max(0, min(w, x0)), max(0, min(w, x1))
        y0, y1 = max(0, min(h, y0)), max(0, min(h, y1))
        return img[y0:y1, x0:x1]
