"""`rig doctor` says what to do next: against the emulators, against devices that
are not there, and without opening anything (`--offline`)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.doctor_advice import camera_warnings, next_step, tilt_warnings
from rig.emulate import EmulatedRig, rewrite_urls
from rig.guide.emulator import GrblEmulator
from tests.simrig import small_config

ROOT = Path(__file__).resolve().parents[1]


def doctor(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, ["doctor", *args])
    return r.exit_code, r.output


def with_urls(tmp: Path, urls: dict[str, str], name: str = "rig.toml") -> Path:
    """examples/sim.toml with some device URLs replaced (section → URL)."""
    text = (ROOT / "examples" / "sim.toml").read_text()
    text = text.replace(
        'catalog = "dishes.toml"', f'catalog = "{ROOT / "examples" / "dishes.toml"}"'
    )
    for section, url in urls.items():
        text, n = re.subn(
            rf'(\[{re.escape(section)}\]\n(?:[^\[\n]*\n)*?)url = "sim"', rf'\1url = "{url}"', text
        )
        assert n == 1, section
    path = tmp / name
    path.write_text(text)
    return path


def blocks(output: str) -> dict[str, list[str]]:
    """Each device's lines, by the device's name."""
    out: dict[str, list[str]] = {}
    current = ""
    for line in output.splitlines():
        m = re.match(r"(OK  |FAIL) (\S+(?: \S+)*?)\s{2,}", line)
        if m:
            current = m.group(2)
            out[current] = [line]
        elif line.startswith("     ") and current:
            out[current].append(line)
        else:
            current = ""
    return out


@pytest.fixture(scope="module")
def emulated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, str]]]:
    tmp = tmp_path_factory.mktemp("doctor")
    cfg = load_config(small_config(tmp))
    with EmulatedRig(cfg, tmp, replay_frames=20) as em:
        path = tmp / "emulated.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        yield path, em.urls


def test_a_passing_rig_ends_ready_and_an_uncalibrated_imu_warns(emulated) -> None:
    path, urls = emulated
    code, out = doctor("--config", str(path))
    assert code == 0, out
    assert out.count("FAIL") == 0 and "next:" not in out.replace("; next:", "")
    tilt = blocks(out)["tilt platform"]
    # the firmware's fake MPU9250 has zero-g offsets: level reads ~2.6° until calibrated
    measured = float(re.search(r"measured tilt ([\d.]+)°", tilt[1]).group(1))  # type: ignore[union-attr]
    assert 1.5 < measured < 4.0
    assert any("WARN the IMU was never calibrated" in ln for ln in tilt)
    assert f"rig tilt calibrate --url {urls['tilt.url']}" in out
    last = out.strip().splitlines()[-1]
    assert last.startswith(f"ready: rig sweep --config {path} --dish sauce-dish --seconds 30")
    assert last.endswith("(1 warning(s) above)")

    # calibrating it (on the emulated level surface) makes the warning go away
    r = CliRunner().invoke(main, ["tilt", "calibrate", "--url", urls["tilt.url"]])
    assert r.exit_code == 0, r.output
    code, out = doctor("--config", str(path), "--only", "tilt")
    assert code == 0 and "WARN" not in out, out
    assert out.strip().endswith("checked: tilt")


def test_only_selects_devices(emulated) -> None:
    path, _ = emulated
    code, out = doctor("--config", str(path), "--only", "guide", "--only", "epuck")
    assert code == 0, out
    assert set(blocks(out)) == {"guide", "robot epuck (epuck2)"}
    code, out = doctor("--config", str(path), "--only", "robots")
    assert set(blocks(out)) == {"robot epuck (epuck2)", "robot khepera (khepera4)"}
    code, out = doctor("--config", str(path), "--only", "wheel")
    assert code == 2 and "this config has robots, guide, lights, camera, tilt" in out


def test_every_failing_device_ends_with_one_next_step(tmp_path: Path) -> None:
    path = with_urls(
        tmp_path,
        {
            "robots.epuck": "serial:///dev/rfcomm77",
            "robots.khepera": "serial:///dev/no-such-khepera",
            "guide": "serial:///dev/no-such-tty?baud=115200",
            "lights": "fakehub://1-2",  # the fake tree's ganged hub
            "camera": "opencv:///dev/no-such-video",
            "tilt": "tcp://127.0.0.1:9",  # discard port: refused
        },
    )
    code, out = doctor("--config", str(path))
    assert code == 1
    b = blocks(out)
    assert len(b) == 6 and all(lines[0].startswith("FAIL") for lines in b.values()), out
    for lines in b.values():
        assert lines[-1].startswith("     next: "), lines
        assert sum(ln.startswith("     next: ") for ln in lines) == 1
    steps = {name: lines[-1].removeprefix("     next: ") for name, lines in b.items()}
    assert steps["robot epuck (epuck2)"].startswith("sudo rfcomm bind /dev/rfcomm77 <MAC> 2")
    assert "plug in the Arduino" in steps["guide"]
    assert "switches each port's power" in steps["lights"]
    assert steps["camera"].startswith("v4l2-ctl --list-devices")
    assert steps["tilt platform"].startswith("rig tilt deploy pi@127.0.0.1")
    assert "ready:" not in out and "6 device(s) failed" in out


def test_a_guide_whose_settings_are_wrong_points_to_guide_setup(tmp_path: Path) -> None:
    with GrblEmulator({22: 1.0, 20: 1.0, 132: 200.0}) as emu:
        path = with_urls(tmp_path, {"guide": emu.url})
        code, out = doctor("--config", str(path), "--only", "guide")
    assert code == 1
    assert blocks(out)["guide"][-1] == f"     next: rig guide setup --config {path}"


def test_grbl_settings_that_differ_from_the_config_warn_until_setup(tmp_path: Path) -> None:
    with GrblEmulator({22: 0.0, 20: 0.0, 102: 800.0}) as emu:
        path = with_urls(tmp_path, {"guide": emu.url})
        code, out = doctor("--config", str(path), "--only", "guide")
        assert code == 0, out
        warn = [ln for ln in blocks(out)["guide"] if "WARN" in ln]
        assert len(warn) == 1 and "$102=800.000 (config: 640.000)" in warn[0]
        assert warn[0].endswith(f"next: rig guide setup --config {path}")
        r = CliRunner().invoke(main, ["guide", "setup", "--config", str(path), "--yes"])
        assert r.exit_code == 0, r.output
        code, out = doctor("--config", str(path), "--only", "guide")
        assert code == 0 and "WARN" not in out, out


def test_a_camera_whose_exposure_cannot_be_locked_warns(tmp_path: Path) -> None:
    # OpenCV's file backend has no exposure controls, like a ZED over plain UVC.
    video = tmp_path / "v.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (1280, 720))
    for i in range(12):
        w.write(np.full((720, 1280, 3), 10 * i, np.uint8))
    w.release()
    path = with_urls(tmp_path, {"camera": f"opencv://{video}"})
    code, out = doctor("--config", str(path), "--only", "camera")
    assert code == 0, out
    lines = blocks(out)["camera"]
    assert any("WARN exposure could not be locked" in ln for ln in lines), out
    assert any("WARN auto white balance could not be switched off" in ln for ln in lines)


def test_camera_and_tilt_warnings_read_what_the_devices_report() -> None:
    locked = {"auto_exposure": "set 1", "exposure": "set 50", "auto_wb": "set 0"}
    assert camera_warnings("opencv://0", locked) == []
    drifted = dict(locked, exposure="set 50, reads back 156")
    assert "exposure could not be locked" in camera_warnings("opencv://0", drifted)[0]
    state = {"imu": {"ok": True, "calibrated": True, "error": None}}
    assert tilt_warnings("tcp://pi:8765", {"imu_error": None}, state) == []
    state["imu"]["calibrated"] = False
    assert "rig tilt calibrate --url tcp://pi:8765" in tilt_warnings("tcp://pi:8765", {}, state)[0]
    broken = {"imu": {"ok": False, "calibrated": False, "error": "no MPU9250 at 0x68"}}
    assert "no working IMU (no MPU9250 at 0x68)" in tilt_warnings("tcp://pi:8765", {}, broken)[0]


@pytest.mark.parametrize(
    ("kind", "url", "error", "step"),
    [
        # the drivers' own wordings (rig/transport/ssh.py, serialport.py, rig/guide/driver.py)
        (
            "khepera4",
            "ssh://root@khepera4?command=kh4server",
            "TransportError: ...: SSH to khepera4:22 failed: Server 'khepera4' not found in "
            "known_hosts (add it after checking its fingerprint: ssh-keyscan ...)",
            "check the robot's host key, then: ssh-keyscan khepera4 >> ~/.ssh/known_hosts",
        ),
        (
            "khepera4",
            "ssh://root@khepera4?command=kh4server",
            "TransportError: ...: authentication as 'root' on khepera4:22 failed: ...",
            "install your SSH key on the robot: ssh-copy-id root@khepera4",
        ),
        (
            "guide",
            "serial:///dev/ttyACM0",
            "DeviceTimeout: guide serial:///dev/ttyACM0: no banner after a soft reset",
            "flash GRBL 1.1 on the Arduino",
        ),
        (
            "lights",
            "usbhub://1-2",
            "DeviceError: lights usbhub://1-2: no libusb backend for pyusb (...); install libusb",
            "install libusb: sudo apt install libusb-1.0-0",
        ),
        (
            "epuck2",
            "tcp://192.168.1.20:1000",
            "TransportTimeout: tcp://192.168.1.20:1000: connect timed out",
            "selector 15 (Wi-Fi firmware)",
        ),
    ],
)
def test_next_steps_follow_the_drivers_words(kind: str, url: str, error: str, step: str) -> None:
    assert next_step(kind, url, error, "my.toml").startswith(step)


def test_a_camera_that_is_not_side_by_side_points_to_zed_left_eye() -> None:
    import numpy as np

    from rig.camera.frame import left_eye

    with pytest.raises(ValueError) as e:  # the driver's own words, not a copy of them
        left_eye(np.zeros((720, 1280, 3), np.uint8), 1280)
    error = f"DeviceError: camera opencv:///dev/video0: frame 0: {e.value}"
    assert "camera.zed_left_eye = false" in next_step("camera", "opencv:///dev/video0", error, "c")


def test_permission_errors_lead_to_setup_udev() -> None:
    for kind, url in (("lights", "usbhub://05e3:0608"), ("guide", "serial:///dev/ttyACM0")):
        step = next_step(kind, url, "DeviceError: ... permission denied ...", "my.toml")
        assert step.startswith("rig setup udev --config my.toml --install")


def test_offline_checks_forms_without_opening(tmp_path: Path) -> None:
    code, out = doctor("--config", str(ROOT / "examples" / "rig.toml"), "--offline")
    assert code == 0, out
    assert out.count("URL form OK") == 6 and "config OK" in out
    bad = with_urls(tmp_path, {"lights": "usb://1-2", "guide": "/dev/ttyACM0"})
    code, out = doctor("--config", str(bad), "--offline")
    assert code == 1
    assert "expected usbhub://LOCATION" in out and "serial:///dev/ttyACM0" in out  # did you mean
    assert blocks(out)["lights"][-1].startswith("     next: fix the URL: docs/hardware-setup.md#")
