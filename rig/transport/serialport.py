"""`serial:///dev/ttyACM0?baud=115200`: USB serial, Bluetooth `/dev/rfcommN`, ptys.

pyserial is imported here only, when a serial URL is opened. The port is opened
with `exclusive=True` so a second program (a forgotten `screen`, ModemManager)
fails loudly instead of stealing bytes from the driver.
"""

from __future__ import annotations

import contextlib
import errno
import select
import termios
import time
from typing import Any

from rig.transport import TransportError, TransportTimeout
from rig.transport.url import ParsedUrl, parse

_OPTIONS = {"baud", "rtscts", "exclusive"}


class SerialTransport:
    def __init__(self, url: str, port: Any) -> None:
        self.url = url
        self._port = port

    def write(self, data: bytes) -> None:
        import serial

        try:
            self._port.write(data)
            self._port.flush()
        except serial.SerialTimeoutException as e:
            raise TransportTimeout(f"{self.url}: write stalled ({e})") from e
        except (serial.SerialException, OSError, termios.error, TypeError, AttributeError) as e:
            # termios.error: tcdrain on a pty whose master went away (EIO).
            # TypeError/AttributeError: pyserial after close() from another thread.
            raise TransportError(f"{self.url}: write failed: {e}") from e

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        import serial

        deadline = time.monotonic() + max(0.0, timeout_s)
        try:
            while True:
                if not self._port.is_open:
                    raise TransportError(f"{self.url}: port closed")
                left = deadline - time.monotonic()
                # Our own select (the port is non-blocking, timeout=0) rather than
                # changing pyserial's timeout per call, which re-runs tcsetattr. Wake
                # every 50 ms so a close() from another thread is noticed.
                wait = max(0.0, min(left, 0.05))
                ready, _, _ = select.select([self._port.fileno()], [], [], wait)
                if ready:
                    data = self._port.read(max_bytes)
                    if data:
                        return bytes(data)
                if left <= 0:
                    raise TransportTimeout(f"{self.url}: nothing received in {timeout_s:.3g} s")
        except serial.SerialException as e:
            # pyserial's wording for a vanished device (USB unplugged, rfcomm dropped,
            # pty master closed) is "device reports readiness to read but returned no data".
            raise TransportError(f"{self.url}: link lost: {e}") from e
        except (OSError, termios.error, ValueError, TypeError, AttributeError) as e:
            raise TransportError(f"{self.url}: link lost: {e}") from e

    def close(self) -> None:
        # Closing a vanished device must never mask the error that got us here.
        with contextlib.suppress(Exception):
            self._port.close()


def _parse_serial(url: str) -> tuple[ParsedUrl, int]:
    u = parse(url, "serial")
    u.take(_OPTIONS)
    if u.host:
        raise TransportError(
            f"{url}: expected serial:///dev/NAME (three slashes, an absolute device path)"
        )
    if not u.path:
        raise TransportError(f"{url}: no device path")
    baud = int(u.number("baud", 115200, 50, 4_000_000))
    u.flag("rtscts", False)
    u.flag("exclusive", True)
    return u, baud


def check_serial(url: str, default_port: int | None = None) -> None:
    _parse_serial(url)


def open_serial(url: str, timeout_s: float) -> SerialTransport:
    u, baud = _parse_serial(url)
    try:
        import serial
    except ImportError as e:  # pragma: no cover - pyserial is a core dependency
        raise TransportError(f"{url}: pyserial is not installed ({e})") from e
    try:
        port = serial.Serial(
            u.path,
            baudrate=baud,
            timeout=0,
            write_timeout=timeout_s,
            rtscts=u.flag("rtscts", False),
            exclusive=u.flag("exclusive", True),
        )
    except (serial.SerialException, OSError, ValueError) as e:
        raise TransportError(f"{url}: cannot open {u.path}: {e}{_open_hint(u.path, e)}") from e
    return SerialTransport(url, port)


def _open_hint(path: str, e: BaseException) -> str:
    """What to do about the three usual reasons a port does not open."""
    code = getattr(e, "errno", None)
    text = str(e)
    if code == errno.ENOENT or "No such file" in text:
        if path.startswith("/dev/rfcomm"):
            return (
                f" (bind it first: `sudo rfcomm bind {path} <MAC> <channel>`; channel 2 "
                "for an e-puck2, 1 for a Khepera IV)"
            )
        return " (is it plugged in? `ls /dev/ttyACM* /dev/ttyUSB*` lists serial ports)"
    if code == errno.EACCES or "Permission denied" in text:
        return (
            f" (no permission: join the group owning {path}, usually dialout: "
            "`rig setup udev --config RIG.toml` prints the rules and the commands)"
        )
    if "exclusively lock" in text or code in (errno.EBUSY, errno.EAGAIN):
        return " (another program has it open: screen, minicom, ModemManager, another rig?)"
    return ""
