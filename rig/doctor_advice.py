"""What `rig doctor` tells the person at the rig to do next: one step per failing
device, chosen from the error's own words, and the warnings a device that opened
can still deserve (an uncalibrated tilt IMU, a camera whose exposure is not
locked). Pure functions of the device kind, its URL and what it said, so every
message is testable without the device. Steps point at a command, or at the
section of docs/hardware-setup.md that explains the device."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any
from urllib.parse import urlsplit

GUIDE = "docs/hardware-setup.md"
SECTIONS = {
    "epuck2": "e-puck2",
    "khepera4": "khepera-iv",
    "guide": "linear-guide-grbl",
    "lights": "usb-hub-lights",
    "camera": "camera",
    "tilt": "tilt-platform",
    "access": "access-without-root",
}


def section(kind: str) -> str:
    return f"{GUIDE}#{SECTIONS[kind]}"


def _host(url: str) -> str:
    return urlsplit(url).hostname or "HOST"


def _serial_path(url: str) -> str:
    return urlsplit(url).path or "/dev/ttyACM0"


def next_step(kind: str, url: str, error: str, config_path: str) -> str:
    """The one thing to do about a device that did not open or answer."""
    e = error.lower()
    if "permission denied" in e or "no permission" in e or "access denied" in e:
        return f"rig setup udev --config {config_path} --install  ({section('access')})"
    if kind in ("epuck2", "khepera4"):
        return _robot_step(kind, url, e)
    if kind == "guide":
        return _guide_step(url, e, config_path)
    if kind == "lights":
        return _lights_step(url, e)
    if kind == "camera":
        return _camera_step(url, e)
    if kind == "tilt":
        return _tilt_step(url, e)
    return f"see {GUIDE}"


def _robot_step(kind: str, url: str, e: str) -> str:
    path = _serial_path(url)
    channel = 2 if kind == "epuck2" else 1
    if path.startswith("/dev/rfcomm") and ("no such file" in e or "bind it first" in e):
        return f"sudo rfcomm bind {path} <MAC> {channel}  ({section(kind)})"
    if "known_hosts" in e:
        host = _host(url)
        return f"check the robot's host key, then: ssh-keyscan {host} >> ~/.ssh/known_hosts"
    if "authentication" in e:
        return (
            f"install your SSH key on the robot: ssh-copy-id root@{_host(url)}  ({section(kind)})"
        )
    if kind == "epuck2" and urlsplit(url).scheme == "tcp":
        return f"selector 15 (Wi-Fi firmware), and check the robot's IP  ({section(kind)})"
    if kind == "epuck2":
        return f"turn the selector to 3 (Bluetooth) and reset the robot  ({section(kind)})"
    if "command not found" in e or ("not found" in e and "kh4server" in e):
        return f"put kh4server on the robot and name it in ?command=  ({section(kind)})"
    return f"switch the robot on and check its link  ({section(kind)})"


def _guide_step(url: str, e: str, config_path: str) -> str:
    if "$132" in e or "travel" in e:
        return f"rig guide setup --config {config_path}"
    if "alarm" in e:
        return (
            f"rig guide status --config {config_path}, then rig guide home --config {config_path}"
        )
    if "no such file" in e or "plugged in" in e:
        return f"plug in the Arduino (ls /dev/ttyACM*) and set guide.url  ({section('guide')})"
    if "banner" in e or "no reply" in e or "timeout" in e or "within" in e:
        return f"flash GRBL 1.1 on the Arduino; baud 115200  ({section('guide')})"
    return f"see {section('guide')}"


def _lights_step(url: str, e: str) -> str:
    if "libusb" in e:
        return "install libusb: sudo apt install libusb-1.0-0"
    if "no usb hub at" in e:
        return f"find the hub's location with lsusb -t and set lights.url  ({section('lights')})"
    if "switch" in e or "ganged" in e:
        return f"use a hub that switches each port's power  ({section('lights')})"
    return f"check with rig lights status --url {url}  ({section('lights')})"


def _camera_step(url: str, e: str) -> str:
    if "asked for" in e:
        return "pick a mode the camera has: v4l2-ctl --list-formats-ext; set camera.width/height"
    if "cannot open" in e:
        return f"v4l2-ctl --list-devices, then set camera.url  ({section('camera')})"
    if "side-by-side" in e:
        return (
            "a ZED streams both eyes side by side at twice camera.width; any other camera: "
            f"set camera.zed_left_eye = false  ({section('camera')})"
        )
    return f"see {section('camera')}"


def _tilt_step(url: str, e: str) -> str:
    if "refused" in e or "not running" in e:
        return f"rig tilt deploy pi@{_host(url)}  ({section('tilt')})"
    return f"is the Pi on the network? ping {_host(url)}  ({section('tilt')})"


# --- warnings for devices that work ----------------------------------------------------------


def tilt_warnings(url: str, hello: Mapping[str, Any] | None, state: Mapping[str, Any]) -> list[str]:
    """From the firmware's `hello` and `get_state` (firmware/pi_zero/PROTOCOL.md)."""
    out = []
    imu = state.get("imu") or {}
    error = (hello or {}).get("imu_error") or imu.get("error")
    if error or imu.get("ok") is False:
        out.append(
            f"no working IMU ({error or 'imu.ok is false'}): the tilt is not measured; "
            f"next: check the MPU9250's I2C wiring  ({section('tilt')})"
        )
    elif imu.get("calibrated") is False:
        out.append(
            "the IMU was never calibrated: its zero-g offsets make a level platform read a "
            "few degrees (about 2.6° on the emulated part); next: stop the robot on a level "
            f"surface, then rig tilt calibrate --url {url}"
        )
    auth = (hello or {}).get("auth") or {}
    if auth.get("required") and not auth.get("authenticated"):
        out.append(
            "this firmware gives control only to a client holding its shared secret, and "
            "this connection has none: rig sweep would be refused (unauthorized); next: set "
            "[tilt] secret_file to the file given to rig tilt deploy --secret-file"
        )
    warning = (hello or {}).get("imu_warning")
    if warning:
        out.append(f"{warning}; next: check the measured tilt against a spirit level")
    return out


def guide_warnings(settings: Mapping[int, float], guide: Any, config_path: str) -> list[str]:
    """GRBL's `$$` (as read at connect) against what the config's [guide] implies."""
    from rig.guide.setup import diff, format_value, plan

    changes = diff(plan(guide, settings), settings)
    if not changes:
        return []
    shown = ", ".join(
        f"${c.number}={'?' if c.old is None else format_value(c.number, c.old)} "
        f"(config: {format_value(c.number, c.new)})"
        for c in changes
    )
    return [
        f"GRBL's settings differ from the config: {shown}; next: rig guide setup "
        f"--config {config_path}"
    ]


def camera_warnings(url: str, controls: Mapping[str, str]) -> list[str]:
    """From OpenCvCamera.controls: what the driver asked of V4L2 and what it got."""
    out = []
    ae = controls.get("auto_exposure", "")
    exp = controls.get("exposure", "")
    if ae.startswith("not") or not exp or exp.startswith("not") or "reads back" in exp:
        got = f"auto_exposure: {ae or 'not tried'}; exposure: {exp or 'not set'}"
        out.append(
            f"exposure could not be locked ({got}): white and UV frames would be exposed "
            f"differently; next: lock it with the camera's own tool and check with "
            f"v4l2-ctl --get-ctrl  ({section('camera')})"
        )
    wb = controls.get("auto_wb", "")
    if wb.startswith("not") or "reads back" in wb:
        out.append(
            f"auto white balance could not be switched off ({wb}); next: lock it with the "
            f"camera's own tool  ({section('camera')})"
        )
    return out
