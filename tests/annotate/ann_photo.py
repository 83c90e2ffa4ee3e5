"""A pair job made from a photo-rig scene (tests.photorig) as the pipeline makes one
from a session: marker limits over the whole height span, the rim's radius range, the
dish's radius at the camera height (test_box_texture, test_silhouette_range)."""

from __future__ import annotations

import base64

from rig.annotate import tasks
from rig.annotate.boxes import rim_radius_range
from rig.annotate.dispatch import DISH_SPAN_MM
from rig.annotate.markers import DEFAULT_MARKER_RADIUS_MM, ColourModel, MarkerLimits
from tests.photorig import PhotoRig, Scene
from tests.photorig.scene import Frame

RIM_MAX_MM = DISH_SPAN_MM - 20.0  # the photo dishes' rim at most this high


def photo_job(rig: PhotoRig, scene: Scene, white: Frame, uv: Frame) -> tasks.PairJob:
    fx, h = scene.fx_px, scene.camera_height_mm
    lo = MarkerLimits.for_scale(fx / h, DEFAULT_MARKER_RADIUS_MM)
    hi = MarkerLimits.for_scale(fx / (h - DISH_SPAN_MM), DEFAULT_MARKER_RADIUS_MM)
    return tasks.PairJob(
        base64.b64encode(rig.encode(uv.image)),
        base64.b64encode(rig.encode(white.image)),
        scene.width,
        scene.height,
        ColourModel.from_catalog(scene.ink_rgb),
        MarkerLimits(lo.min_area * 0.5, hi.max_area, (lo.expected_area + hi.expected_area) / 2),
        "grasp",
        1,
        True,
        scene.dish_radius_px,
        rim_radius_px=rim_radius_range(scene.dish_diameter_mm, fx, h, RIM_MAX_MM),
    )
