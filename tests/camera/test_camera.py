"""Camera sources on generated videos and image sequences, and the OpenCV driver's
property handling and timestamps against a scripted VideoCapture."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from rig.camera import open_camera
from rig.camera.frame import CapturedFrame, exposure_start, left_eye
from rig.camera.opencv import OpenCvCamera
from rig.camera.replay import EndOfStream
from rig.clock import SimClock
from rig.config import CameraConfig
from rig.devices import Camera, DeviceError

W, H = 64, 48


def cfg(url: str, **kw: Any) -> CameraConfig:
    base: dict[str, Any] = {"width": W, "height": H, "fps": 30.0, "exposure_ms": 8.0}
    base.update(kw)
    return CameraConfig(url=url, **base)


def write_video(path: Path, n: int, width: int = W, zed: bool = False) -> None:
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (width, H))
    assert out.isOpened()
    for i in range(n):
        img = np.full((H, width, 3), 20 * i + 10, np.uint8)
        if zed:
            img[:, width // 2 :] = 250  # right eye bright, left eye the ramp
        out.write(img)
    out.release()


def write_images(folder: Path, n: int, gray: bool = False) -> None:
    folder.mkdir()
    for i in range(n):
        img = np.full((H, W) if gray else (H, W, 3), 10 * i, np.uint8)
        if not gray:
            img[0, 0] = (i, 2 * i, 3 * i)
        cv2.imwrite(str(folder / f"f{i:03d}.png"), img)
    (folder / "notes.txt").write_text("not an image")


def test_video_file_frames_and_fixed_fps_timestamps(tmp_path: Path) -> None:
    write_video(tmp_path / "v.mp4", 5)
    cam = open_camera(cfg(f"file://{tmp_path}/v.mp4?start=100"), SimClock())
    assert isinstance(cam, Camera)
    frames = [cam.read() for _ in range(5)]
    with pytest.raises(EndOfStream, match="after 5 frames"):
        cam.read()
    cam.close()
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    assert [f.t for f in frames] == pytest.approx([100 + i / 30 for i in range(5)])
    for i, f in enumerate(frames):
        assert isinstance(f, CapturedFrame) and f.t_source == "fps"
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
        assert f.image.mean() == pytest.approx(20 * i + 10, abs=4)  # mp4v is lossy
        assert (f.exposure_s, f.readout_s) == (0.008, 0.0184)


def test_zed_side_by_side_video_is_cropped_to_the_left_eye(tmp_path: Path) -> None:
    write_video(tmp_path / "zed.mp4", 2, width=2 * W, zed=True)
    cam = open_camera(cfg(f"file://{tmp_path}/zed.mp4", zed_left_eye=True))
    f = cam.read()
    assert cam.width == W and f.image.shape == (H, W, 3)
    assert f.image[:, : W - 8].mean() == pytest.approx(10, abs=4)  # none of the 250 right eye


def test_zed_crop_is_a_left_view() -> None:
    img = np.zeros((2, 8, 3), np.uint8)
    img[:, 4:] = 255
    eye = left_eye(img, 4)
    assert eye.shape == (2, 4, 3) and eye.max() == 0 and eye.base is img
    with pytest.raises(ValueError, match="expected 2 × 5"):
        left_eye(img, 5)


def test_image_directory_exact_pixels_in_name_order(tmp_path: Path) -> None:
    write_images(tmp_path / "seq", 4)
    cam = open_camera(cfg(f"file://{tmp_path}/seq/?start=0"), SimClock())
    frames = [cam.read() for _ in range(4)]
    assert [tuple(f.image[0, 0]) for f in frames] == [(i, 2 * i, 3 * i) for i in range(4)]
    assert [f.t for f in frames] == pytest.approx([0, 1 / 30, 2 / 30, 3 / 30])
    with pytest.raises(EndOfStream):
        cam.read()


def test_glob_of_gray_images_becomes_bgr_and_loops(tmp_path: Path) -> None:
    write_images(tmp_path / "g", 3, gray=True)
    cam = open_camera(cfg(f"file://{tmp_path}/g/f*.png?loop=1&start=0"))
    frames = [cam.read() for _ in range(7)]
    assert frames[0].image.shape == (H, W, 3)
    assert [int(f.image[5, 5, 0]) for f in frames] == [0, 10, 20, 0, 10, 20, 0]
    assert frames[6].seq == 6 and frames[6].t == pytest.approx(6 / 30)


def test_paced_replay_sleeps_on_the_clock(tmp_path: Path) -> None:
    write_images(tmp_path / "p", 3)
    clock = SimClock(start=50.0)
    cam = open_camera(cfg(f"file://{tmp_path}/p"), clock)
    [cam.read() for _ in range(3)]
    # unpaced: no virtual time passed
    assert clock.now() == 50.0
    paced = open_camera(cfg(f"file://{tmp_path}/p?pace=1"), clock)
    for _ in range(3):
        f = paced.read()
        assert clock.now() == pytest.approx(f.t + f.exposure_s + f.readout_s)
    assert clock.now() == pytest.approx(50.0 + 2 / 30 + 0.0264)


def test_file_frame_size_must_match_config(tmp_path: Path) -> None:
    write_images(tmp_path / "s", 1)
    cam = open_camera(cfg(f"file://{tmp_path}/s", width=80))
    with pytest.raises(DeviceError, match="is 64x48, camera config says 80x48"):
        cam.read()


def test_exposure_start_model() -> None:
    assert exposure_start(10.0, 0.008, 0.0184, "eof") == pytest.approx(10.0 - 0.0264)
    assert exposure_start(10.0, 0.008, 0.0184, "sor") == pytest.approx(9.992)
    assert exposure_start(10.0, 0.008, 0.0184, "soe") == 10.0
    with pytest.raises(ValueError):
        exposure_start(0, 0, 0, "mid")


class ScriptedCapture:
    """Stands in for cv2.VideoCapture: records set() calls, answers get() like a
    V4L2 camera that supports some controls and not others."""

    def __init__(
        self,
        source: Any,
        api: int,
        *,
        size: tuple[int, int] = (2 * W, H),
        supports: set[int] | None = None,
        stamps_ms: list[float] | None = None,
    ) -> None:
        self.source, self.api = source, api
        self.sets: list[tuple[int, float]] = []
        self.props: dict[int, float] = {
            cv2.CAP_PROP_FRAME_WIDTH: size[0],
            cv2.CAP_PROP_FRAME_HEIGHT: size[1],
            cv2.CAP_PROP_FPS: 30.0,
        }
        self.supports = supports if supports is not None else {cv2.CAP_PROP_BUFFERSIZE}
        self.stamps = list(stamps_ms or [])
        self.released = False
        self.n = 0

    def isOpened(self) -> bool:  # cv2's name
        return True

    def set(self, prop: int, value: float) -> bool:
        self.sets.append((prop, value))
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FPS):
            return True  # like V4L2: accepted, then clamped to a mode it has
        if prop in self.supports:
            self.props[prop] = value
            return True
        return False

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamps[self.n - 1] if self.stamps else 0.0
        return self.props.get(prop, -1.0)

    def read(self) -> tuple[bool, np.ndarray]:
        self.n += 1
        w, h = int(self.props[cv2.CAP_PROP_FRAME_WIDTH]), int(self.props[cv2.CAP_PROP_FRAME_HEIGHT])
        img = np.zeros((h, w, 3), np.uint8)
        img[:, w // 2 :] = 200
        return True, img

    def release(self) -> None:
        self.released = True


def make_cam(clock: SimClock, **kw: Any) -> tuple[OpenCvCamera, ScriptedCapture]:
    caps: list[ScriptedCapture] = []

    def factory(source: Any, api: int) -> ScriptedCapture:
        caps.append(ScriptedCapture(source, api, **kw))
        return caps[0]

    cam = OpenCvCamera(
        "opencv://0", 0, cfg("opencv://0", zed_left_eye=True), clock, capture_factory=factory
    )
    return cam, caps[0]


def test_opencv_sets_size_buffer_and_tries_manual_exposure() -> None:
    cam, cap = make_cam(SimClock(1000.0))
    props = [p for p, _ in cap.sets]
    assert (cv2.CAP_PROP_FRAME_WIDTH, 2 * W) in cap.sets  # ZED: twice the eye width
    assert (cv2.CAP_PROP_FRAME_HEIGHT, H) in cap.sets
    assert (cv2.CAP_PROP_FPS, 30.0) in cap.sets
    assert (cv2.CAP_PROP_BUFFERSIZE, 1) in cap.sets
    assert (cv2.CAP_PROP_AUTO_EXPOSURE, 1) in cap.sets
    assert (cv2.CAP_PROP_AUTO_EXPOSURE, 0.25) in cap.sets  # the older mapping, tried next
    assert cv2.CAP_PROP_EXPOSURE not in props  # no manual mode: exposure left alone
    assert (cv2.CAP_PROP_AUTO_WB, 0) in cap.sets
    assert cam.controls["buffersize"] == "set 1"
    assert cam.controls["auto_exposure"].startswith("not supported")
    assert cam.controls["auto_wb"].startswith("not supported")


def test_opencv_sets_exposure_when_manual_mode_exists() -> None:
    supports = {
        cv2.CAP_PROP_BUFFERSIZE,
        cv2.CAP_PROP_AUTO_EXPOSURE,
        cv2.CAP_PROP_EXPOSURE,
        cv2.CAP_PROP_AUTO_WB,
    }
    cam, cap = make_cam(SimClock(1000.0), supports=supports)
    assert (cv2.CAP_PROP_EXPOSURE, 80.0) in cap.sets  # 8 ms in V4L2's 100 µs units
    assert cam.controls["auto_exposure"] == "set 1" and cam.controls["auto_wb"] == "set 0"


def test_opencv_buffer_timestamp_becomes_start_of_exposure() -> None:
    clock = SimClock(1000.0)
    cam, _ = make_cam(clock, stamps_ms=[999_990.0, 1_000_023.3])
    f0, f1 = cam.read(), cam.read()
    assert f0.t_source == "buffer" and f0.t_raw == pytest.approx(999.99)
    assert f0.t == pytest.approx(999.99 - 0.008 - 0.0184)  # eof: minus exposure and readout
    assert f1.t - f0.t == pytest.approx(0.0333)
    assert f0.image.shape == (H, W, 3) and f0.image.max() == 0  # left eye only
    assert (f0.seq, f1.seq) == (0, 1)


def test_opencv_zero_or_foreign_timestamps_fall_back_to_the_clock() -> None:
    clock = SimClock(1000.0)
    cam, _ = make_cam(clock, stamps_ms=[0.0, 33.3])  # a file-like position, not monotonic
    f0 = cam.read()
    clock.sleep(0.04)
    f1 = cam.read()
    assert (f0.t_source, f1.t_source) == ("clock", "clock")
    assert f0.t_raw == 1000.0 and f1.t_raw == pytest.approx(1000.04)
    assert f0.t == pytest.approx(1000.0 - 0.0264)


def test_opencv_refuses_a_different_frame_size() -> None:
    with pytest.raises(DeviceError, match=r"asked for 128x48 \(ZED side by side.*gives 1280x720"):
        make_cam(SimClock(), size=(1280, 720))


def test_opencv_backend_on_a_real_file_reports_missing_controls(tmp_path: Path) -> None:
    write_video(tmp_path / "v.mp4", 3)
    cam = open_camera(cfg(f"opencv://{tmp_path}/v.mp4"))
    try:
        f = cam.read()
        assert f.image.shape == (H, W, 3)
        assert f.t_source == "clock"  # a file's POS_MSEC is media time, not CLOCK_MONOTONIC
        assert isinstance(cam, OpenCvCamera)
        assert cam.controls["buffersize"].startswith("not supported")
    finally:
        cam.close()


def test_open_camera_errors_name_the_url(tmp_path: Path) -> None:
    for url, msg in [
        ("sim", "rig.sim"),
        ("opencv:///dev/no-such-video9", r"cannot open '/dev/no-such-video9'"),
        ("opencv://x1", "expected opencv://INDEX"),
        ("opencv://0?stamp=mid", "stamp='mid'"),
        ("opencv://0?speed=1", "unknown option 'speed'"),
        (f"file://{tmp_path}/missing.mp4", "does not exist"),
        (f"file://{tmp_path}/*.png", "no files match"),
        (f"file://{tmp_path}?pace=maybe", "not a yes/no value"),
        ("rtsp://cam", "expected opencv://INDEX"),
    ]:
        with pytest.raises(DeviceError, match=msg) as e:
            open_camera(cfg(url))
        if url != "sim":
            assert url.split("?")[0] in str(e.value)


def test_importing_drivers_loads_no_hardware_stack() -> None:
    code = (
        "import sys, rig, rig.camera, rig.guide, rig.lighting, rig.guide.codec, "
        "rig.guide.driver, rig.lighting.usbhub, rig.lighting.fakehub, rig.camera.opencv, "
        "rig.camera.replay, rig.cli.guide, rig.cli.lights, rig.cli.camera\n"
        "bad = [m for m in ('cv2', 'usb', 'serial') if m in sys.modules]\n"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
