"""PCA9685 register writes, and the firmware's config file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from tiltfw.config import ConfigError, FirmwareConfig, config_from_dict, load_config
from tiltfw.servos import PCA9685Servos, pca9685_counts, pca9685_prescale

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero"


class RecordingBus:
    def __init__(self) -> None:
        self.writes: list[tuple[int, int, int]] = []

    def write_byte_data(self, addr: int, register: int, value: int) -> None:
        self.writes.append((addr, register, value))


def test_pca9685_prescale_and_counts() -> None:
    # prescale = round(25 MHz / (4096 · 50 Hz)) − 1 = round(122.07) − 1 = 121 (0x79);
    # the real period is 4096 · 122 / 25 MHz = 19988.5 µs, so 1500 µs is
    # 1500 / 19988.5 · 4096 = 307.4 → 307 counts.
    assert pca9685_prescale(50.0) == 121
    assert pca9685_counts(1500.0, 121) == 307
    assert pca9685_counts(500.0, 121) == 102
    assert pca9685_counts(2500.0, 121) == 512


def test_pca9685_writes() -> None:
    bus = RecordingBus()
    servos = PCA9685Servos(bus, channels=(0, 1, 2), sleep=lambda s: None)  # type: ignore[arg-type]
    assert bus.writes[:2] == [(0x40, 0x00, 0x30), (0x40, 0xFE, 121)]  # sleep+AI, prescale
    bus.writes.clear()
    servos.set_pulses((1500.0, 1500.0, 1500.0))
    # Channel 1: LED1_ON_L = 0x06 + 4 = 0x0A; ON = 0, OFF = 307 = 0x0133.
    assert bus.writes[4:8] == [
        (0x40, 0x0A, 0),
        (0x40, 0x0B, 0),
        (0x40, 0x0C, 0x33),
        (0x40, 0x0D, 0x01),
    ]
    bus.writes.clear()
    servos.relax()
    assert bus.writes[3] == (0x40, 0x09, 0x10)  # LED0_OFF_H full-off bit


def test_shipped_config_loads() -> None:
    cfg = load_config(str(FIRMWARE_DIR / "tiltfw.json"))
    assert cfg.limits.max_tilt_deg == 15.0
    assert cfg.servos[0].us_per_deg == pytest.approx(11.111)


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"config.limits.max_tilt: unknown key"):
        config_from_dict({"limits": {"max_tilt": 10}})
    with pytest.raises(ConfigError, match=r"servos\[1\].sign: expected an integer"):
        config_from_dict({"servos": [{}, {"sign": 1.5}, {}]})
    with pytest.raises(ConfigError, match="max_tilt_deg must be in"):
        config_from_dict({"limits": {"max_tilt_deg": 20}})
    with pytest.raises(ConfigError, match="expected a list of 3"):
        config_from_dict({"servos": [{}]})


def test_config_file_errors(tmp_path: Path) -> None:
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_config(str(p))
    p.write_text(json.dumps({"watchdog_s": 0.5}))
    assert load_config(str(p)).watchdog_s == 0.5
    assert FirmwareConfig().watchdog_s == 1.0
