"""The silhouette's size tolerance comes from the heights the dish can stand at: its rim
between the floor and DISH_SPAN_MM less the catalog's height above it (the span the
marker sizes allow), at the frame's camera height. A dish anywhere in that span keeps
its silhouette (and so its markers); an outline no rim in the span can make is refused.
"""

from __future__ import annotations

import base64

import pytest
from ann_photo import photo_job
from ann_synth import jpeg_bytes, uv_frame, white_frame

from rig.annotate import tasks
from rig.annotate.boxes import (
    SILHOUETTE_FIT,
    dish_silhouette,
    iou,
    silhouette_bounds,
)
from rig.annotate.dispatch import DISH_SPAN_MM, JobMaker
from rig.annotate.markers import DEFAULT_MARKER_RADIUS_MM, ColourModel
from rig.annotate.source import CameraInfo, DishInfo, Frame
from tests.photorig import PhotoRig, Scene

W, H = 640, 360
CAM = CameraInfo(W, H, 30.0, 320.0, 320.0, 319.5, 179.5)
# the catalog's dinner plate (green ink: the synthetic UV frames' own)
PLATE = DishInfo("dinner-plate", 2, 220.0, 24.0, 228.0, (90, 255, 120), "grasp", "plate")


def _maker() -> JobMaker:
    colour = ColourModel.from_catalog(PLATE.ink_rgb)
    return JobMaker.for_session(PLATE, colour, False, True, DEFAULT_MARKER_RADIUS_MM)


def _pair(h: float, rim_mm: float) -> tuple[tasks.PairJob, float]:
    """A job of the plate seen from `h` with its rim `rim_mm` over the floor (the grasp
    marker on its top, height_mm higher), and the rim's radius in pixels."""
    r = PLATE.diameter_mm / 2 * CAM.fx / (h - rim_mm)
    m = DEFAULT_MARKER_RADIUS_MM * CAM.fx / (h - rim_mm - PLATE.height_mm)
    c = (320.0, 180.0)
    white = base64.b64encode(jpeg_bytes(white_frame((W, H), (*c, r))))
    uv = base64.b64encode(jpeg_bytes(uv_frame((W, H), [(*c, m)], dish=(*c, r))))
    fr_w = Frame(0, 0.0, None, white, "jpeg", None)
    fr_u = Frame(1, 1 / 30, None, uv, "jpeg", None)
    return _maker().job(CAM, h, fr_u, fr_w), r


@pytest.mark.parametrize("rim_mm", [0.0, 103.0, DISH_SPAN_MM - PLATE.height_mm])
def test_a_dish_anywhere_in_the_height_span_keeps_its_silhouette_and_marker(
    rim_mm: float,
) -> None:
    # the start of a sweep (camera 380 mm over the floor): the plate on the tilt
    # platform of a Khepera (rim 103 mm up) looks 1.37x its radius on the floor, which
    # the fixed 1.35 tolerance refused, and its marker was lost with its silhouette
    job, r = _pair(380.0, rim_mm)
    out = tasks.process_pair(job)
    assert out.silhouette is not None
    assert max(out.silhouette.a, out.silhouette.b) == pytest.approx(r, rel=0.03)
    assert out.keypoints is not None and out.keypoints.grasp is not None
    assert abs(out.keypoints.grasp[0] - 320.0) < 0.5 and abs(out.keypoints.grasp[1] - 180.0) < 0.5


def test_the_size_range_follows_the_camera_height_and_the_catalog_height() -> None:
    m = _maker()
    for h in (380.0, 500.0, 680.0):
        rim = m.rim_radius_px(CAM, h)
        assert rim is not None
        lo, hi = rim
        assert lo == pytest.approx(PLATE.diameter_mm / 2 * CAM.fx / h)
        assert hi == pytest.approx(
            PLATE.diameter_mm / 2 * CAM.fx / (h - (DISH_SPAN_MM - PLATE.height_mm))
        )
        b_lo, b_hi = silhouette_bounds(m.radius_px(CAM, h), (lo, hi))
        assert (b_lo, b_hi) == pytest.approx((SILHOUETTE_FIT[0] * lo, SILHOUETTE_FIT[1] * hi))
    # a dish taller than the span stands on the floor: its range is the floor's alone
    tall = JobMaker.for_session(
        DishInfo("vase", 9, 100.0, 200.0, 110.0, (90, 255, 120), "grasp"),
        m.colour,
        False,
        True,
        3.0,
    )
    r = tall.rim_radius_px(CAM, 500.0)
    assert r is not None and r[0] == pytest.approx(r[1])
    # no camera height recorded: no range from a guessed one (the fixed tolerance holds)
    assert m.rim_radius_px(CAM, None) is None


@pytest.mark.parametrize("factor", [0.7, 1.25])
def test_an_outline_no_rim_in_the_span_makes_is_refused(factor: float) -> None:
    # from 600 mm the plate's rim is 58.7 px on the floor, 74.3 px at the span's top: a
    # disc 0.7x the floor's or 1.25x the top's is something else, not this dish
    h = 600.0
    m = _maker()
    rim = m.rim_radius_px(CAM, h)
    assert rim is not None
    far, near = rim
    r = factor * (far if factor < 1 else near)
    img = white_frame((W, H), (320.0, 180.0, r))
    full = (W, H)
    got = dish_silhouette(img, 1.0, (320.0, 180.0), m.radius_px(CAM, h), full, (far, near))
    assert got is None
    # the same disc at the range's own ends is kept
    for r_ok in (far, near):
        img = white_frame((W, H), (320.0, 180.0, r_ok))
        ok = dish_silhouette(img, 1.0, (320.0, 180.0), m.radius_px(CAM, h), full, (far, near))
        assert ok is not None and max(ok.a, ok.b) == pytest.approx(r_ok, rel=0.03)


def test_the_silhouette_does_not_shrink_into_a_pebbled_dish() -> None:
    # a real photo of gravel as the dish, on a cluttered table, glare, haze and JPEG 60
    # (the bench's photo gravel/clutter/glare haze q60 row, its white frame 6): the fixed
    # 0.8 floor let the circle fit inside the pebbles' texture at 0.87 of the dish's
    # radius, and the tight box made from it had IoU 0.74. The dish lies on the floor,
    # where a rim looks its smallest: nothing smaller than 0.9 of that is its outline.
    scene = Scene(
        dish="gravel",
        background="clutter",
        hidden_fraction=0.2,
        seed=5,
        glare_spots=4,
        haze=0.35,
        jpeg_quality=60,
    )
    rig = PhotoRig(scene)
    frames = [rig.frame(s) for s in range(8)]  # in order: the nuisances' draws are sequential
    white, uv = frames[6], frames[7]
    r = scene.dish_radius_px
    job = photo_job(rig, scene, white, uv)
    out = tasks.process_pair(job)
    assert out.silhouette is not None
    assert max(out.silhouette.a, out.silhouette.b) >= SILHOUETTE_FIT[0] * r
    assert out.tight is not None and out.tight.box is not None
    assert iou(out.tight.box, white.truth["box_px"]) >= 0.9
