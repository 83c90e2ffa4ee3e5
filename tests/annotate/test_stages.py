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


# --- labels, export, summary ---------------------------------------------------------------


def test_box_choice_tight_when_found_else_the_square_box_at_the_camera_height():
    from rig.annotate.labels import choose_box, in_image, tilt_angles

    tight = (100.0, 80.0, 300.0, 260.0)
    c = choose_box(True, tight, "", (200.0, 170.0), 100.0, 500.0, 500.0, (640, 360))
    assert c.mode == "tight" and c.box == tight and c.square == (150.0, 120.0, 250.0, 220.0)
    c = choose_box(True, None, "no circle", (200.0, 170.0), 100.0, 500.0, 500.0, (640, 360))
    assert c.mode == "square" and c.box == c.square and "no circle" in c.note
    c = choose_box(False, tight, "", (200.0, 170.0), 100.0, 500.0, 250.0, (640, 360))
    assert c.mode == "square" and c.box == (100.0, 70.0, 300.0, 270.0) and c.note == ""
    assert in_image([(-1.0, 5.0, 2), (639.0, 359.0, 2), (3.0, 360.0, 2)], 640, 360) == [
        (0.0, 0.0, 0),
        (639.0, 359.0, 2),
        (0.0, 0.0, 0),
    ]
    deg, direction = tilt_angles((0.0, -5.0))
    assert deg == pytest.approx(5.0) and direction == pytest.approx(270.0)
    assert tilt_angles(None) == (None, None) and tilt_angles((0.0, 0.0)) == (0.0, 0.0)


def test_exporter_writes_every_file_of_a_kept_label_and_the_summary_adds_up(tmp_path):
    import json

    from rig.annotate.export import Exporter
    from rig.annotate.labels import Label
    from rig.annotate.options import Options
    from rig.annotate.summary import RunResult, SessionStats, build_summary

    out = Exporter(tmp_path / "ds", {3: "soup-bowl"}, ("train", "val"), True, True, 4, 0)
    img = base64.b64encode(jpeg_bytes(white_frame(SIZE, (160, 90, 50))))
    lb = Label(
        "s", 4, 5, 0.1, 3, "soup-bowl", 320, 180, (160.0, 90.0), 1.0,
        [(160.0, 90.0, 2)], [1.0], (110.0, 40.0, 210.0, 140.0), "tight", split="val",
    )  # fmt: skip
    kept = out.keep(lb, img, None)
    out.drop("s", 6, 7, "no marker", None, "ink hidden")
    out.close()
    files = out.finish()
    root = tmp_path / "ds"
    assert kept.image == "images/val/s_000004.jpg" and (root / kept.image).read_bytes()
    assert (root / "labels" / "val" / "s_000004.txt").read_text().startswith("3 ")
    assert (root / "manifest.csv").read_text().count("\n") == 2
    assert "no marker" in (root / "dropped.csv").read_text()
    coco = json.loads((root / "annotations" / "val.json").read_text())
    assert len(coco["annotations"]) == 1 and files["coco"] == [
        "annotations/train.json",
        "annotations/val.json",
    ]
    assert (root / "report" / "contact_sheet.png").exists()
    st = SessionStats("s.mcap", "s", frames=4, pairs_seen=2, kept=1)
    st.dropped["no marker"] += 1
    res = RunResult(True, dict(out.yolo.counts), out.coverage_summary(), files, [], None)
    summary = build_summary(Options(out=root), [st], res, 2.0)
    assert summary["pairs_seen"] == 2 == summary["pairs_kept"] + summary["pairs_dropped"]
    assert summary["split_fractions"] == {"train": 0.0, "val": 1.0}
    assert summary["timing"]["pairs_per_s"] == 1.0 and summary["task"] == "pose"


def test_calibrate_searches_at_the_marker_size_of_each_frames_height(grasp_session):
    # --calibrate must detect at the size detection uses, not at a guess from the width
    from rig.annotate.source import session_info

    info, reader = session_info(grasp_session, "g")
    assert info.camera is not None
    maker = JobMaker.for_session(
        info.dish, ColourModel.from_catalog(info.dish.ink_rgb), False, True, 3.0
    )
    heights: list[float | None] = []

    def sizes(h):
        heights.append(h)
        return maker.limits(info.camera, h)

    cal = calibrate_session(reader, maker.colour, 20, limits=sizes)
    assert len(heights) == cal.info["frames"] == 20
    assert all(h is not None and h > 0 for h in heights)  # the guide's recorded height
    assert cal.info["blobs"] >= 10
