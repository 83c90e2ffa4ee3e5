"""`rig setup udev`: rules from the config, with a fake sysfs tree for the IDs."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.config import LightsConfig, load_config
from rig.devices import DeviceError
from rig.lighting import open_lights
from rig.lighting.fakehub import default_hubs, make_backend
from rig.transport.serialport import _open_hint
from rig.udev import udev_rules

ROOT = Path(__file__).resolve().parents[2]


def config(tmp: Path, lights: str, guide: str, epuck: str = "sim") -> Path:
    text = (ROOT / "examples" / "sim.toml").read_text()
    text = text.replace(
        'catalog = "dishes.toml"', f'catalog = "{ROOT / "examples" / "dishes.toml"}"'
    )
    text = text.replace('[guide]\nurl = "sim"', f'[guide]\nurl = "{guide}"')
    text = text.replace('[lights]\nurl = "sim"', f'[lights]\nurl = "{lights}"')
    text = text.replace('kind = "epuck2"\nurl = "sim"', f'kind = "epuck2"\nurl = "{epuck}"')
    path = tmp / "rig.toml"
    path.write_text(text)
    return path


def fake_sysfs(tmp: Path) -> Path:
    sysfs = tmp / "sys"
    hub = sysfs / "bus" / "usb" / "devices" / "1-2.3"
    hub.mkdir(parents=True)
    (hub / "idVendor").write_text("05e3\n")
    (hub / "idProduct").write_text("0608\n")
    usb = sysfs / "devices" / "usb1" / "1-1"
    iface = usb / "1-1:1.0"
    iface.mkdir(parents=True)
    (usb / "idVendor").write_text("2341\n")
    (usb / "idProduct").write_text("0043\n")
    tty = sysfs / "class" / "tty" / "ttyACM0"
    tty.mkdir(parents=True)
    (tty / "device").symlink_to(iface)
    return sysfs


def rule_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln and not ln.startswith("#")]


def test_rules_name_the_hub_and_the_arduino_by_their_ids(tmp_path: Path) -> None:
    cfg = load_config(
        config(
            tmp_path, "usbhub://1-2.3", "serial:///dev/ttyACM0?baud=115200", "serial:///dev/rfcomm0"
        )
    )
    rules = udev_rules(cfg, sysfs=fake_sysfs(tmp_path))
    assert rule_lines(rules.text) == [
        'SUBSYSTEM=="usb", DEVTYPE=="usb_device", ATTR{idVendor}=="05e3", ATTR{idProduct}=="0608", '
        'MODE="0660", GROUP="dialout"',
        'SUBSYSTEM=="tty", ATTRS{idVendor}=="2341", ATTRS{idProduct}=="0043", MODE="0660", '
        'GROUP="dialout", SYMLINK+="rig-guide"',
        'SUBSYSTEM=="tty", KERNEL=="rfcomm[0-9]*", MODE="0660", GROUP="dialout"',
    ]
    assert "used by robot(s) epuck" in rules.text
    assert "udevadm control --reload-rules && sudo udevadm trigger" in rules.text


def test_without_sysfs_the_rules_fall_back_to_known_ids_and_the_location(tmp_path: Path) -> None:
    cfg = load_config(config(tmp_path, "usbhub://1-2.3", "serial:///dev/ttyACM0"))
    lines = rule_lines(udev_rules(cfg, sysfs=tmp_path / "empty").text)
    assert (
        lines[0]
        == 'SUBSYSTEM=="usb", DEVTYPE=="usb_device", KERNEL=="1-2.3", MODE="0660", GROUP="dialout"'
    )
    assert sum('ATTRS{idVendor}=="2341"' in ln for ln in lines) == 3  # UNO variants
    assert any('ATTRS{idVendor}=="1a86", ATTRS{idProduct}=="7523"' in ln for ln in lines)
    vidpid = load_config(config(tmp_path, "usbhub://05E3:0610", "sim"))
    assert (
        'ATTR{idVendor}=="05e3", ATTR{idProduct}=="0610"' in udev_rules(vidpid, sysfs=tmp_path).text
    )


def test_cli_prints_and_installs(tmp_path: Path) -> None:
    path = config(tmp_path, "usbhub://05e3:0608", "sim")
    r = CliRunner().invoke(main, ["setup", "udev", "--config", str(path)])
    assert r.exit_code == 0, r.output
    assert 'ATTR{idVendor}=="05e3", ATTR{idProduct}=="0608"' in r.output
    assert "sudo tee /etc/udev/rules.d/70-rig.rules" in r.output
    target = tmp_path / "70-rig.rules"
    r = CliRunner().invoke(
        main, ["setup", "udev", "--config", str(path), "--install", "--rules-file", str(target)]
    )
    assert r.exit_code == 0, r.output
    assert f"wrote {target}: lights hub 05e3:0608, rfcomm serial ports" in r.output
    assert 'ATTR{idProduct}=="0608"' in target.read_text()
    assert "udevadm" in r.output  # ran it, or says how to


def test_install_where_it_cannot_write_says_how(tmp_path: Path) -> None:
    path = config(tmp_path, "usbhub://05e3:0608", "sim")
    target = tmp_path / "no-such-dir" / "70-rig.rules"
    r = CliRunner().invoke(
        main, ["setup", "udev", "--config", str(path), "--install", "--rules-file", str(target)]
    )
    assert r.exit_code == 1 and f"cannot write {target}" in r.output and "sudo tee" in r.output
    assert "Traceback" not in r.output


def test_bad_config_is_one_clear_error(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["setup", "udev", "--config", str(tmp_path / "nope.toml")])
    assert r.exit_code == 1 and "file not found" in r.output


def test_a_group_that_is_not_a_name_is_refused(tmp_path: Path) -> None:
    # the group is written into a rule file that udev (root) reads
    rig_toml = str(ROOT / "examples" / "rig.toml")
    bad = 'dialout", RUN+="/bin/sh -c id'
    r = CliRunner().invoke(main, ["setup", "udev", "--config", rig_toml, "--group", bad])
    assert r.exit_code == 1 and "not a group name" in r.output and "SUBSYSTEM" not in r.output
    r = CliRunner().invoke(main, ["setup", "udev", "--config", rig_toml, "--group", "plugdev"])
    assert r.exit_code == 0 and 'GROUP="plugdev"' in r.output


def test_permission_errors_of_the_drivers_name_the_command() -> None:
    denied = PermissionError(errno.EACCES, "Permission denied")
    assert "rig setup udev --config" in _open_hint("/dev/ttyACM0", denied)
    assert "rig setup udev --config" in _open_hint("/dev/rfcomm0", denied)
    backend = make_backend(default_hubs())
    backend.fail_open = errno.EACCES
    with pytest.raises(DeviceError, match=r"permission denied.*rig setup udev --config"):
        open_lights(LightsConfig(url="usbhub://1-1"), backend=backend)
