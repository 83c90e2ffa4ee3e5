"""FrameImage: each size decoded once, regions from one full decode, DCT-scaled decodes
within bounds of an area-averaged full decode, bad payloads as None."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from rig.annotate.frame_image import FrameImage


def _scene(w: int = 640, h: int = 360, seed: int = 3) -> np.ndarray:
    """Smooth shading, a disc and small coloured dots: what a rig frame holds."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.dstack([60 + 80 * xx / w, 50 + 60 * yy / h, 90 + 40 * (xx + yy) / (w + h)])
    cv2.circle(img, (w // 2, h // 2), h // 3, (200, 190, 180), -1)
    for _ in range(12):
        c = (int(rng.integers(20, w - 20)), int(rng.integers(20, h - 20)))
        cv2.circle(img, c, 4, (40, 230, 60), -1)
    img += rng.normal(0, 2.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _payload(img: np.ndarray, quality: int = 90) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return base64.b64encode(buf.tobytes())


def test_each_size_is_decoded_once() -> None:
    img = _scene()
    fi = FrameImage(_payload(img), 640, 360)
    a = fi.reduced(4)
    assert a is not None and fi.decodes == 1
    assert fi.reduced(4) is a and fi.decodes == 1
    r1 = fi.region(10, 20, 110, 70)
    r2 = fi.region(300, 100, 400, 200)
    assert fi.decodes == 2  # one full decode serves every region
    assert r1 is not None and r1.shape == (50, 100, 3)
    assert r2 is not None and r2.shape == (100, 100, 3)
    full = fi.full()
    assert full is not None and fi.decodes == 2
    assert np.array_equal(r2, full[100:200, 300:400])


def test_regions_clip_to_the_frame() -> None:
    fi = FrameImage(_payload(_scene()), 640, 360)
    r = fi.region(-30, -10, 50, 40)
    assert r is not None and r.shape == (40, 50, 3)
    r = fi.region(600, 300, 700, 400)
    assert r is not None and r.shape == (60, 40, 3)
    r = fi.region(700, 10, 800, 20)
    assert r is not None and r.size == 0


@pytest.mark.parametrize("k", [2, 4, 8])
def test_reduced_decode_is_close_to_an_area_average(k: int) -> None:
    """A DCT-scaled decode is not bit-equal to averaging a full decode, but on a rig-like
    scene it stays within a grey level of it (mean), 6 at the 99th percentile."""
    img = _scene()
    fi = FrameImage(_payload(img), 640, 360)
    red, full = fi.reduced(k), fi.full()
    assert red is not None and full is not None
    assert red.shape == (-(-360 // k), -(-640 // k), 3)
    ref = cv2.resize(full, (640 // k, 360 // k), interpolation=cv2.INTER_AREA)
    diff = np.abs(red[: ref.shape[0], : ref.shape[1]].astype(np.int16) - ref.astype(np.int16))
    assert float(diff.mean()) < 1.0
    assert float(np.percentile(diff, 99)) <= 6


def test_bad_payloads_give_none() -> None:
    for bad in (b"", b"!!!not base64!!!", base64.b64encode(b"not a jpeg")):
        fi = FrameImage(bad, 640, 360)
        assert fi.reduced(2) is None
        assert fi.region(0, 0, 10, 10) is None
    with pytest.raises(ValueError):
        FrameImage(_payload(_scene()), 640, 360).reduced(3)


def test_is_a_lazy_image() -> None:
    from rig.annotate.frame_image import LazyImage

    img: LazyImage = FrameImage(_payload(_scene()), 640, 360)
    assert img.reduced(2) is not None and (img.width, img.height) == (640, 360)
