"""`--calibrate`: the ink colour and the light thresholds from a session's first
UV and white frames, before the session is annotated."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.annotate import tasks
from rig.annotate.markers import ColourModel, MarkerLimits, calibrate
from rig.annotate.pairing import LightModel, calibrate_light, classify_rows, label_light
from rig.annotate.source import FrameStream
from rig.session import SessionReader


@dataclass(frozen=True)
class Calibration:
    colour: ColourModel
    light: LightModel
    info: dict[str, Any]  # what summary.json reports about it


def calibrate_session(
    reader: SessionReader,
    colour: ColourModel,
    frames: int = 40,
    image_only: bool = False,
    limits: Callable[[float | None], MarkerLimits] | None = None,
) -> Calibration:
    """Models from the first `frames` UV frames (and the white frames among them);
    at most 20 x `frames` frames are read. A frame with a trusted label is used when
    its image agrees; one without (`light_source` "unknown", no /camera/frame, or
    `image_only`) by what its image says, as annotation itself does. `limits` gives the
    marker size at a camera height (mm, None if unknown), as detection uses it: each UV
    frame is searched at the size its own height gives."""
    uv_imgs: list[np.ndarray] = []
    uv_lims: list[MarkerLimits | None] = []
    white_f: list[np.ndarray] = []
    uv_f: list[np.ndarray] = []
    n = 0
    stream = FrameStream(reader)
    for fr in stream:
        n += 1
        if n > 20 * frames or len(uv_imgs) >= frames:
            break
        lab, _ = label_light(fr.meta)
        if image_only:
            lab = "unknown"
        if fr.image_b64 is None or lab not in ("white", "uv", "unknown"):
            continue
        img = tasks.decode(fr.image_b64)
        if img is None:
            continue
        feats = tasks.row_features(img)
        seen = classify_rows(feats, LightModel()).light
        if seen != lab and lab != "unknown":
            continue
        if seen == "uv":
            uv_imgs.append(img)
            if limits is not None:
                h = stream.guide.at(fr.t)
                uv_lims.append(limits(h[0] if h else None))
            uv_f.append(feats)
        elif seen == "white":
            white_f.append(feats)
    cal = calibrate(uv_imgs, colour, uv_lims if limits is not None else None)
    light = calibrate_light(white_f, uv_f, LightModel())
    info = {
        "frames": cal.frames,
        "ink_pixels": cal.ink_pixels,
        "blobs": cal.blobs,
        "blobs_rejected": cal.blobs_rejected,
        "note": cal.note,
    }
    return Calibration(cal.model, light, info)
