"""The pipeline's stages one at a time: the light stage, the window of pairs in
flight, job making, calibration and the summary's counts."""

from __future__ import annotations

import base64
from concurrent.futures import Future
from pathlib import Path

import pytest
from ann_sim import rewrite, run
from ann_synth import jpeg_bytes, mixed_frame, uv_frame, white_frame

from rig.annotate.calibration import calibrate_session
from rig.annotate.dispatch import DEFAULT_HEIGHT_MM, InFlight, JobMaker, _Inline
from rig.annotate.frame_light import FrameLights, frame_label
from rig.annotate.keypoints import K_NINE
from rig.annotate.markers import ColourModel
from rig.annotate.pairing import FrameRef, LightChecker, LightModel, Pair
from rig.annotate.source import CameraInfo, DishInfo, Frame, open_session
from rig.annotate.window import AHEAD, PairWindow
from rig.session import channels

SIZE = (320, 180)
P = 1 / 30


def frame(seq: int, img, light: str | None, source: str = "switch_timestamps") -> Frame:
    meta = None if light is None else {"seq": seq, "light": light, "light_source": source}
    return Frame(seq, seq * P, meta, base64.b64encode(jpeg_bytes(img)), "jpeg", None)


# --- frame_light ---------------------------------------------------------------------------


def test_frames_come_out_in_order_with_the_light_of_their_label_or_their_image():
    w = white_frame(SIZE, (160, 90, 50))
    u = uv_frame(SIZE, [(160, 90, 3)], dish=(160, 90, 50))
    lights = FrameLights(_Inline(), LightChecker(LightModel()))
    frames = [
        frame(0, w, "white"),
        frame(1, u, "uv", "unknown"),  # docs/session-format.md: other tools write this
        frame(2, w, None),  # no /camera/frame at all
        frame(3, mixed_frame(w, u, 90), "uv", "unknown"),
        frame(4, u, "uv"),
    ]
    for fr in frames:
        lab, why, from_image = frame_label(fr.meta, image_only=False)
        lights.push(fr, lab, why, from_image, SIZE[0])
    out = list(lights.ready())
    assert [lit.frame.seq for lit in out] == [0, 1, 2, 3, 4]
    assert [lit.ref.light for lit in out] == ["white", "uv", "white", "mixed", "uv"]
    assert [lit.ref.reason for lit in out][:3] == ["label", "image", "image"]
    # the verdict rides along only when the image decided (so it is counted once)
    assert [lit.verdict is not None for lit in out] == [False, True, True, True, False]
    assert len(lights) == 0


def test_an_undecided_frame_holds_back_the_ones_after_it():
    w = white_frame(SIZE, (160, 90, 50))
    ex = _Inline()
    lights = FrameLights(ex, LightChecker(LightModel()))
    slow: Future = Future()
    ex.submit = lambda *a, **k: slow  # type: ignore[method-assign]
    lights.push(frame(0, w, None), "unknown", "", True, SIZE[0])
    lights.push(frame(1, w, "white"), "white", "", False, SIZE[0])
    assert list(lights.ready()) == [] and lights.pending() == [slow]
    slow.set_result((None, (0, 0)))
    out = list(lights.ready())
    assert [(x.frame.seq, x.ref.light) for x in out] == [(0, "undecodable"), (1, "white")]


# --- window ---------------------------------------------------------------------------------


def inflight(white: int, uv: int, done: bool = True) -> InFlight:
    fut: Future = Future()
    if done:
        fut.set_result(None)
    pair = Pair(FrameRef(uv, uv * P, "uv"), FrameRef(white, white * P, "white"))
    fr = Frame(0, 0.0, None, None, "jpeg", None)
    return InFlight(pair, fr, fr, fut, None, 50.0, False)


def test_a_pair_waits_for_the_uv_frames_around_its_white_frame():
    win = PairWindow(LightModel())
    a, b, c = inflight(0, 1), inflight(2, 3, done=False), inflight(8, 9)
    for p in (a, b, c):
        win.add(p)
    assert win.pop_ready(last_pushed=AHEAD) is None  # frames after it not read yet
    assert win.pop_ready(last_pushed=20) is None  # its neighbour (uv 3) is still running
    b.fut.set_result(None)
    assert win.pop_ready(last_pushed=20) is a
    assert win.pop_ready(last_pushed=20) is b
    assert win.pop_ready(last_pushed=10) is None  # 8 + AHEAD not passed yet
    assert win.pop_ready(last_pushed=10, final=True) is c
    assert len(win) == 0


# --- dispatch ------------------------------------------------------------------------------


DISH = DishInfo("soup-bowl", 3, 160.0, 60.0, 170.0, (40, 255, 90), "nine", "bowl", 90.0, 70.0)
CAM = CameraInfo(640, 360, 30.0, 500.0, 500.0, 319.5, 179.5)


def test_jobs_scale_with_the_camera_height():
    m = JobMaker.for_session(DISH, ColourModel.from_catalog(DISH.ink_rgb), False, True, 3.0)
    assert m.layout == "nine" and m.k == K_NINE
    assert m.radius_px(CAM, 400.0) == pytest.approx(80 * 500 / 400)
    assert m.radius_px(CAM, None) == pytest.approx(80 * 500 / DEFAULT_HEIGHT_MM)
    near, far = m.limits(CAM, 300.0), m.limits(CAM, 600.0)
    assert near.expected_area > far.expected_area and near.max_area > far.max_area
    assert m.ring_scale(CAM, 400.0) is not None and m.ring_scale(CAM, None) is None
    grasp = JobMaker.for_session(
        DishInfo("s", 0, 90.0, 28.0, 96.0, (40, 255, 90), "grasp"),
        m.colour,
        False,
        False,
        3.0,
    )
    assert grasp.k == 1 and grasp.ring_scale(CAM, 400.0) is None
    assert JobMaker.for_session(grasp.dish, m.colour, True, False, 3.0).k == K_NINE  # pose


# --- calibration and counts on recorded sessions -------------------------------------------


def unknown_source(src: Path, dst: Path) -> Path:
    def change(topic: str, d: dict) -> dict:
        if topic == channels.FRAME:
            d["light_source"] = "unknown"
        return d

    return rewrite(src, dst, change)


def test_calibrate_reads_the_light_from_the_image_when_the_source_is_unknown(
    grasp_session, tmp_path
):
    s = unknown_source(grasp_session, tmp_path / "unknown.mcap")
    colour = ColourModel.from_catalog((40, 255, 90))
    labelled = calibrate_session(open_session(grasp_session), colour, 20)
    unknown = calibrate_session(open_session(s), colour, 20)
    assert labelled.info["frames"] == unknown.info["frames"] == 20
    assert unknown.light == labelled.light and unknown.light.source == "calibrated"
    summary = run([s], tmp_path / "ds", calibrate=True)
    assert summary["sessions"][0]["models"]["calibration"]["frames"] == 40
    assert summary["pairs_kept"] > 0


@pytest.mark.parametrize("light", ["both", "image"])
def test_frames_checked_by_their_image_are_counted_once(grasp_session, tmp_path, light):
    s = unknown_source(grasp_session, tmp_path / "unknown.mcap") if light == "image" else None
    summary = run([s or grasp_session], tmp_path / "ds", light=light)
    by_image = summary["frames_by_image_check"]
    assert sum(by_image.values()) <= summary["frames"] == 300
    assert by_image.get("white", 0) <= 150 and by_image.get("uv", 0) <= 150
    if light == "image":  # every frame was classified from its image, once
        assert sum(by_image.values()) == 300
