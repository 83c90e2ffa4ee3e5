"""--calibrate from confirmed marker blobs only: haze, glare and hidden-ink frames of a
photo-based session cannot drag the ink model (issue 8: it was pulled to whitish
(173, 255, 232) and labelled 8 of 9 hidden-ink frames)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from photorig import PhotoRig, Scene

from rig.annotate.markers import ColourModel, MarkerLimits, calibrate, detect_markers

INK = (90, 255, 120)


def _angle(a, b) -> float:
    ca = np.asarray(a, float) - np.mean(a)
    cb = np.asarray(b, float) - np.mean(b)
    c = ca @ cb / (np.linalg.norm(ca) * np.linalg.norm(cb))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _uv_frames(scene: Scene, n: int) -> list[np.ndarray]:
    """n UV frames spread over 8n frames: across several hidden and visible blocks."""
    rig = PhotoRig(scene)
    out = []
    for seq in range(1, 8 * n, 8):
        f = rig.frame(seq)
        out.append(cv2.imdecode(np.frombuffer(rig.encode(f.image), np.uint8), cv2.IMREAD_COLOR))
    return out


def test_haze_glare_and_hidden_ink_do_not_drag_the_ink_model():
    scene = Scene(
        width=640,
        height=360,
        dish="cup",
        background="clutter",
        glare_spots=4,
        haze=0.35,
        jpeg_quality=70,
        hidden_fraction=0.5,
        marker_radius_mm=6.0,  # 4 px radius at 640 x 360, as a 3 mm one at 1280 x 720
        seed=3,
    )
    frames = _uv_frames(scene, 20)
    prior = ColourModel.from_catalog((120, 255, 90))  # a catalog colour 20 degrees off
    lim = MarkerLimits.for_scale(scene.px_per_mm, scene.marker_radius_mm)
    cal = calibrate(frames, prior, lim)
    assert cal.blobs >= 3
    got = cal.model.ink_rgb
    assert _angle(got, INK) < _angle(prior.ink_rgb, INK)  # moved towards the true ink
    assert _angle(got, INK) < 12.0
    # as saturated as the catalog's: never washed out to whitish
    assert np.linalg.norm(np.asarray(got) - np.mean(got)) >= 0.9 * np.linalg.norm(
        np.asarray(prior.ink_rgb) - np.mean(prior.ink_rgb)
    )
    # and hidden-ink frames still give nothing near the dish with the calibrated model
    rig = PhotoRig(scene)
    for seq in range(1, 160, 6):
        if not rig.hidden(seq):
            continue
        f = rig.frame(seq)
        img = cv2.imdecode(np.frombuffer(rig.encode(f.image), np.uint8), cv2.IMREAD_COLOR)
        cx, cy = rig.centre(f.t)
        for m in detect_markers(img, cal.model, lim):
            assert math.hypot(m.x - cx, m.y - cy) > rig.R, (seq, m)
