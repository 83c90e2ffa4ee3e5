"""Servo output back-ends: pigpio (GPIO, hardware-timed) and PCA9685 (I²C PWM board).

Both take pulse widths in µs, one per leg, and `relax()` (no pulses: the servo
goes limp). The hardware libraries are imported when a back-end is opened, so
the rest of the firmware (and every test) runs without them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Callable, Protocol

from tiltfw.mpu9250 import I2CBus


class ServoOutput(Protocol):
    name: str

    def set_pulses(self, pulses_us: Sequence[float]) -> None: ...

    def relax(self) -> None: ...

    def close(self) -> None:
        """Release the hardware; the last pulses keep going on pigpio and PCA9685."""
        ...


class ServoError(RuntimeError):
    pass


class PigpioServos:
    """pigpio's daemon times the pulses in hardware on any GPIO. Run it local-only
    (`pigpiod -l`): otherwise anyone on the network can drive the pins."""

    name = "pigpio"

    def __init__(self, gpios: Sequence[int], host: str = "localhost", port: int = 8888) -> None:
        try:
            import pigpio
        except ImportError as e:
            raise ServoError(
                "pigpio is not installed: sudo apt install python3-pigpio pigpio"
            ) from e
        self._pi: Any = pigpio.pi(host, port)
        if not self._pi.connected:
            raise ServoError(
                f"cannot reach the pigpio daemon at {host}:{port}: "
                "sudo systemctl enable --now pigpiod (started as `pigpiod -l`)"
            )
        self._gpios = tuple(gpios)

    def set_pulses(self, pulses_us: Sequence[float]) -> None:
        for gpio, p in zip(self._gpios, pulses_us):
            self._pi.set_servo_pulsewidth(gpio, int(round(p)))

    def relax(self) -> None:
        for gpio in self._gpios:
            self._pi.set_servo_pulsewidth(gpio, 0)  # 0 = pulses off

    def close(self) -> None:
        self._pi.stop()


# PCA9685 registers (NXP datasheet rev. 4).
PCA_MODE1 = 0x00
PCA_PRESCALE = 0xFE
PCA_LED0_ON_L = 0x06
PCA_OSC_HZ = 25_000_000
PCA_MODE1_SLEEP = 0x10
PCA_MODE1_AI = 0x20  # register auto-increment
PCA_MODE1_RESTART = 0x80
PCA_FULL_OFF = 0x10  # bit 4 of LEDn_OFF_H


def pca9685_prescale(freq_hz: float) -> int:
    return int(round(PCA_OSC_HZ / (4096.0 * freq_hz))) - 1


def pca9685_counts(pulse_us: float, prescale: int) -> int:
    """Pulse width → 12-bit OFF count at the frequency the prescaler really gives."""
    period_us = 1e6 * 4096.0 * (prescale + 1) / PCA_OSC_HZ
    return max(0, min(4095, int(round(pulse_us / period_us * 4096.0))))


class PCA9685Servos:
    """A 16-channel PWM board at 50 Hz; OS-independent (only needs I²C)."""

    name = "pca9685"

    def __init__(
        self,
        bus: I2CBus,
        channels: Sequence[int],
        address: int = 0x40,
        freq_hz: float = 50.0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._bus = bus
        self._address = address
        self._channels = tuple(channels)
        self.prescale = pca9685_prescale(freq_hz)
        # The prescaler can only be written while the oscillator sleeps.
        bus.write_byte_data(address, PCA_MODE1, PCA_MODE1_SLEEP | PCA_MODE1_AI)
        bus.write_byte_data(address, PCA_PRESCALE, self.prescale)
        bus.write_byte_data(address, PCA_MODE1, PCA_MODE1_AI)
        sleep(0.0005)  # oscillator start-up: 500 µs
        bus.write_byte_data(address, PCA_MODE1, PCA_MODE1_AI | PCA_MODE1_RESTART)

    def _write(self, channel: int, on: int, off: int) -> None:
        base = PCA_LED0_ON_L + 4 * channel
        for i, b in enumerate((on & 0xFF, on >> 8, off & 0xFF, off >> 8)):
            self._bus.write_byte_data(self._address, base + i, b)

    def set_pulses(self, pulses_us: Sequence[float]) -> None:
        for ch, p in zip(self._channels, pulses_us):
            self._write(ch, 0, pca9685_counts(p, self.prescale))

    def relax(self) -> None:
        for ch in self._channels:
            self._write(ch, 0, PCA_FULL_OFF << 8)

    def close(self) -> None:
        pass


def open_smbus(bus_number: int) -> I2CBus:
    try:
        from smbus2 import SMBus
    except ImportError as e:
        raise ServoError("smbus2 is not installed: sudo apt install python3-smbus2") from e
    bus: I2CBus = SMBus(bus_number)
    return bus
