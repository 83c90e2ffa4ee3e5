"""Firmware for the rig's three-servo tilt platform (Raspberry Pi Zero W).

Self-contained on purpose: the Pi runs it from a single zip with nothing but
the standard library plus, imported lazily, pigpio or smbus2. `python -m tiltfw
--fake-hardware` runs the same code on a PC against closed-loop fakes.
Written for Python >= 3.9 (Raspberry Pi OS Bullseye) so it runs on older images.
"""

__version__ = "0.1.0"
PROTOCOL_VERSION = 1
