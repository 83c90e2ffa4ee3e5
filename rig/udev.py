"""udev rules that give a non-root user the rig's USB and serial devices.

`rig setup udev` prints (or installs) what `udev_rules(cfg)` writes:
- the lights hub, by VID:PID (from `usbhub://VID:PID`, or read from sysfs for a
  `usbhub://1-2.3` location; a location rule when sysfs cannot say): pyusb's
  control transfers need write access to the hub's `/dev/bus/usb/BBB/DDD` node,
  which is root's by default. Group `dialout`, as uhubctl's own rule
  (mvp/uhubctl `udev/rules.d/52-usb.rules`) uses.
- the guide's Arduino serial port, by VID:PID (sysfs, else the IDs the Arduino
  AVR core's `boards.txt` lists for the UNO, plus the CH340 of common clones),
  with a stable name `/dev/rig-guide`;
- Bluetooth serial ports `/dev/rfcommN` (e-puck2, Khepera IV over `rfcomm bind`).

systemd's default rules (`50-udev-default.rules`) already give `tty[A-Z]*[0-9]`
(ttyACM, ttyUSB) and `rfcomm[0-9]*` to group dialout, so on most distributions
the serial side only needs the user in that group; the rules make it explicit
and add the symlink. Pure functions: sysfs is read through a root path that
tests point elsewhere.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from rig.config import RigConfig

RULES_FILE = "/etc/udev/rules.d/70-rig.rules"
GROUP = "dialout"
RELOAD = ("udevadm control --reload-rules", "udevadm trigger")

# Arduino AVR core boards.txt, uno.vid.N/uno.pid.N; 1a86:7523 is WCH's CH340, the
# USB-serial chip of most UNO clones.
ARDUINO_UNO_IDS = (
    ("2341", "0043"),
    ("2341", "0001"),
    ("2a03", "0043"),
    ("2341", "0243"),
    ("1a86", "7523"),
)

_VIDPID = re.compile(r"([0-9a-fA-F]{4}):([0-9a-fA-F]{4})")
_LOCATION = re.compile(r"\d+-\d+(?:\.\d+)*")


@dataclass(frozen=True)
class UdevRules:
    text: str
    devices: tuple[str, ...]  # what the rules cover, for the summary


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip().lower()
    except OSError:
        return None


def hub_ids(url: str, sysfs: Path) -> tuple[str, str] | str | None:
    """(vid, pid) of the lights hub, or its location when sysfs cannot name the IDs,
    or None when the URL is not a real hub."""
    parts = urlsplit(url)
    if parts.scheme != "usbhub":
        return None
    sel = parts.netloc
    if m := _VIDPID.fullmatch(sel):
        return m.group(1).lower(), m.group(2).lower()
    if _LOCATION.fullmatch(sel):
        dev = sysfs / "bus" / "usb" / "devices" / sel
        vid, pid = _read(dev / "idVendor"), _read(dev / "idProduct")
        if vid and pid:
            return vid, pid
        return sel
    return None


def serial_path(url: str) -> str | None:
    parts = urlsplit(url)
    return parts.path if parts.scheme == "serial" and parts.path else None


def tty_usb_ids(dev_path: str, sysfs: Path) -> tuple[str, str] | None:
    """VID:PID of the USB device behind /dev/ttyACM0 (sysfs: the tty's device is the
    USB interface, its parent the device with idVendor/idProduct)."""
    name = Path(dev_path).name
    iface = sysfs / "class" / "tty" / name / "device"
    for cand in (iface / "..", iface / ".." / ".."):
        vid, pid = _read(cand / "idVendor"), _read(cand / "idProduct")
        if vid and pid:
            return vid, pid
    return None


def udev_rules(cfg: RigConfig, sysfs: Path = Path("/sys"), group: str = GROUP) -> UdevRules:
    lines = [
        "# rig: the rig's USB and serial devices for users in group "
        f"{group!r} (written by `rig setup udev`)",
        f"# from {cfg.path}",
        "# install: copy to " + RULES_FILE + ", then: sudo " + " && sudo ".join(RELOAD),
        f"# and join the group once: sudo usermod -aG {group} $USER (then log in again)",
        "",
    ]
    covered: list[str] = []
    hub = hub_ids(cfg.lights.url, sysfs)
    if isinstance(hub, tuple):
        lines += [
            f"# lights: USB hub {hub[0]}:{hub[1]} ({cfg.lights.url}); pyusb writes its control "
            "endpoint",
            f'SUBSYSTEM=="usb", DEVTYPE=="usb_device", ATTR{{idVendor}}=="{hub[0]}", '
            f'ATTR{{idProduct}}=="{hub[1]}", MODE="0660", GROUP="{group}"',
            "",
        ]
        covered.append(f"lights hub {hub[0]}:{hub[1]}")
    elif isinstance(hub, str):
        lines += [
            f"# lights: the USB hub at {hub} ({cfg.lights.url}); its VID:PID was not readable "
            "here, so the rule matches the location (a USB3 hub's other half sits at the same "
            "port path on the other bus: use usbhub://VID:PID to cover both)",
            f'SUBSYSTEM=="usb", DEVTYPE=="usb_device", KERNEL=="{hub}", MODE="0660", '
            f'GROUP="{group}"',
            "",
        ]
        covered.append(f"lights hub at {hub}")
    guide_dev = serial_path(cfg.guide.url)
    if guide_dev is not None and not guide_dev.startswith("/dev/rfcomm"):
        ids = tty_usb_ids(guide_dev, sysfs)
        known = [ids] if ids else list(ARDUINO_UNO_IDS)
        where = "read from sysfs" if ids else "the Arduino UNO's IDs and the CH340 of clones"
        lines.append(
            f"# guide: the Arduino's serial port {guide_dev} ({where}); also /dev/rig-guide"
        )
        for vid, pid in known:
            lines.append(
                f'SUBSYSTEM=="tty", ATTRS{{idVendor}}=="{vid}", ATTRS{{idProduct}}=="{pid}", '
                f'MODE="0660", GROUP="{group}", SYMLINK+="rig-guide"'
            )
        lines.append("")
        covered.append(f"guide serial port {guide_dev}")
    rfcomm = [r.name for r in cfg.robots if (serial_path(r.url) or "").startswith("/dev/rfcomm")]
    lines += [
        "# Bluetooth serial ports made by `rfcomm bind` (e-puck2 channel 2, Khepera IV "
        "channel 1)" + (f"; used by robot(s) {', '.join(rfcomm)}" if rfcomm else ""),
        f'SUBSYSTEM=="tty", KERNEL=="rfcomm[0-9]*", MODE="0660", GROUP="{group}"',
        "",
    ]
    covered.append("rfcomm serial ports")
    return UdevRules("\n".join(lines), tuple(covered))


__all__ = ["GROUP", "RELOAD", "RULES_FILE", "UdevRules", "hub_ids", "tty_usb_ids", "udev_rules"]
