"""MPU9250 driver against register byte vectors and a register-level fake bus."""

from __future__ import annotations

import logging

import pytest
from tiltfw import mpu9250 as reg
from tiltfw.fakes import FakeMPU9250Bus
from tiltfw.mpu9250 import MPU9250, ImuError, ImuSample, decode_sample, identify


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


def test_decode_documented_byte_vector() -> None:
    # 14 bytes from 0x3B, big-endian int16: accel x y z, temperature, gyro x y z.
    data = bytes.fromhex(
        "4000"  # ax = 16384 LSB → 1.0 g (±2 g: 16384 LSB/g)
        "c000"  # ay = −16384 → −1.0 g
        "2000"  # az = 8192 → 0.5 g
        "0535"  # temp = 1333 → 1333/333.87 + 21 = 24.9926 °C
        "0083"  # gx = 131 → 1.0 °/s (±250 °/s: 131 LSB/(°/s))
        "ff7d"  # gy = −131 → −1.0 °/s
        "7fff"  # gz = 32767 → 250.13 °/s (full scale)
    )
    s = decode_sample(list(data))
    assert s.accel_g == pytest.approx((1.0, -1.0, 0.5))
    assert s.gyro_dps == pytest.approx((1.0, -1.0, 32767 / 131))
    assert s.temp_c == pytest.approx(1333 / 333.87 + 21)


def test_decode_rejects_a_short_read() -> None:
    with pytest.raises(ImuError, match="14 bytes"):
        decode_sample([0] * 13)


def test_init_sequence_matches_the_register_map_and_waits_after_reset() -> None:
    clock = ManualClock()
    bus = FakeMPU9250Bus(None, now=clock.now)
    ident = MPU9250(bus, sleep=clock.sleep).init()
    assert ident.part == "MPU9250" and ident.warning is None
    assert bus.writes == [
        (0x6B, 0x80),  # PWR_MGMT_1: reset
        (0x6B, 0x01),  # wake, PLL clock (after ≥ 100 ms)
        (0x1A, 0x03),  # CONFIG: DLPF 41 Hz
        (0x1D, 0x03),  # ACCEL_CONFIG2
        (0x19, 9),  # SMPLRT_DIV: 100 Hz
        (0x1B, 0x00),  # GYRO_CONFIG ±250 °/s
        (0x1C, 0x00),  # ACCEL_CONFIG ±2 g
    ]
    assert clock.t >= 0.1


def test_the_fake_chip_really_needs_the_100ms() -> None:
    clock = ManualClock()
    bus = FakeMPU9250Bus(None, now=clock.now)
    with pytest.raises(ImuError, match="stopped answering during init"):
        MPU9250(bus, sleep=lambda s: None).init()


@pytest.mark.parametrize(("who", "part"), [(0x73, "MPU9255"), (0x70, "MPU6500")])
def test_clone_is_accepted_with_a_clear_warning(
    who: int, part: str, caplog: pytest.LogCaptureFixture
) -> None:
    clock = ManualClock()
    bus = FakeMPU9250Bus(None, who_am_i=who, now=clock.now)
    with caplog.at_level(logging.WARNING):
        ident = MPU9250(bus, sleep=clock.sleep).init()
    assert ident.part == part
    assert ident.warning is not None
    assert f"0x{who:02x}" in ident.warning and "clone" in ident.warning
    assert ident.warning in caplog.text


@pytest.mark.parametrize("who", [0x00, 0x68, 0xFF])
def test_other_who_am_i_is_an_error_naming_what_to_check(who: int) -> None:
    with pytest.raises(ImuError, match=rf"0x{who:02x}; expected 0x71 .*wiring"):
        identify(who)


def test_no_device_at_the_address() -> None:
    bus = FakeMPU9250Bus(None, address=0x69)
    with pytest.raises(ImuError, match="no IMU answers at I²C address 0x68"):
        MPU9250(bus, address=0x68, sleep=lambda s: None).init()


def test_read_is_one_14_byte_block_from_0x3b() -> None:
    calls = []

    class Bus:
        def read_i2c_block_data(self, addr: int, register: int, length: int) -> list[int]:
            calls.append((addr, register, length))
            return list(bytes.fromhex("0000 0000 4000 0000 0000 0000 0000"))

    s = MPU9250(Bus()).read()  # type: ignore[arg-type]
    assert calls == [(0x68, 0x3B, 14)]
    assert s.accel_g == (0.0, 0.0, 1.0)


def test_fake_bus_encodes_as_the_chip_and_honours_full_scale() -> None:
    bus = FakeMPU9250Bus(None)
    s = ImuSample((0.5, -0.25, 1.0), (10.0, -20.0, 0.5), 30.0)
    assert decode_sample(list(bus.encode(s))).accel_g == pytest.approx(s.accel_g, abs=1 / 16384)
    bus.write_byte_data(reg.ADDRESS, reg.ACCEL_CONFIG, 0x08)  # ±4 g: 8192 LSB/g
    raw = bus.encode(s)
    assert int.from_bytes(raw[0:2], "big", signed=True) == 4096  # 0.5 g
