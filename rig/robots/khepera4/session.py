"""The kh4server conversation over any Transport (serial/Bluetooth, or the stdin/
stdout of `kh4server` run through an SSH channel). Implements DeviceSession.

Stop policy, decided from the K-Team facts:
- `stop()`, the dead-man and link trouble send **`D,0,0`**: in speed mode a zero
  speed *actively holds* the wheels, so a robot carrying up to 2 kg of dishes and
  the tilt platform brakes at once and does not roll when the load shifts.
- `close()` sends `D,0,0` and then **`L,0,0`**: once stopped, idle the motors so
  they do not sit powered holding position (heat, battery, hum) after the program
  has gone, and the robot can be pushed by hand. `L,0,0` alone would only cut
  the drive and let a loaded robot coast, hence brake first.
"""

from __future__ import annotations

import time

from rig.devices import DeviceTimeout
from rig.robots.khepera4 import codec
from rig.robots.khepera4.codec import ProtocolError
from rig.robots.link import Reading
from rig.transport import Transport, TransportError, TransportTimeout
from rig.transport.stream import StreamReader

BATTERY_MV = 0  # `V,0` → battery voltage in mV
_NOISE = bytes(b for b in range(256) if b < 0x20 or b >= 0x7F)


class Kh4Session:
    def __init__(
        self,
        transport: Transport,
        reply_timeout_s: float = 0.5,
        handshake_timeout_s: float = 5.0,
        sensors_every: int = 10,
    ) -> None:
        self.url = transport.url
        self._t = transport
        self._r = StreamReader(transport)
        self._reply_timeout_s = reply_timeout_s
        self._handshake_timeout_s = handshake_timeout_s
        self._sensors_every = sensors_every
        self._cycle = 0
        self._speed_sent: tuple[int, int] | None = None
        self._stopped = False
        self.version = ""
        self.released = False  # True once `L,0,0` was confirmed on close

    def ask(self, command: bytes, timeout_s: float | None = None) -> codec.Reply:
        """Send one command and wait for its reply; lines that are not (banners,
        the server's own printf output, a reply that came too late) are skipped."""
        timeout_s = self._reply_timeout_s if timeout_s is None else timeout_s
        self._r.discard()  # never let a stale reply answer this command
        self._t.write(command)
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                line = self._r.read_until(b"\n", max(0.0, left), max_bytes=512)
            except TransportTimeout:
                raise TransportTimeout(
                    f"{self.url}: no reply to {command.strip().decode()!r} in {timeout_s:.3g} s"
                ) from None
            # Line noise (NULs, 0xFF, a half-sent byte) before a reply must not hide
            # it: no reply starts with a control or non-ASCII byte.
            line = line.lstrip(_NOISE)
            if codec.is_reply_to(line, command):
                reply = codec.parse_reply(line)
                assert reply is not None
                return codec.expect(reply, command)

    def handshake(self) -> Reading:
        """`B` (firmware version) until kh4server answers: it may still be starting
        (over SSH it prints a banner first, and reads nothing until it is up); then
        `I` (reset encoders) and a first `R`, `N`, `V,0`."""
        self._r.drain(quiet_s=0.05, max_s=0.3)
        deadline = time.monotonic() + self._handshake_timeout_s
        while True:
            try:
                reply = self.ask(codec.encode("B"), timeout_s=0.5)
                break
            except TransportTimeout:
                if time.monotonic() > deadline:
                    raise DeviceTimeout(
                        f"{self.url}: no answer to 'B' in {self._handshake_timeout_s:.3g} s: "
                        "is kh4server running on the other end?"
                    ) from None
        self.version = reply.text()[2:]
        self._r.drain(quiet_s=0.02, max_s=0.2)
        # `I`: zero the 32-bit encoders, so a long session starts as far from their
        # wrap as it can (odometry is relative to the first reading either way).
        self.ask(codec.encode("I"))
        reading = self._poll(sensors=True)
        self._cycle = 1
        return reading

    def exchange(self, left: int, right: int) -> Reading | None:
        if (left, right) != self._speed_sent:
            self._speed_sent = None  # unknown until confirmed: resend after a failure
            self.ask(codec.encode("D", left, right))
            self._speed_sent = (left, right)
            self._stopped = (left, right) == (0, 0)
        sensors = self._cycle % self._sensors_every == 0
        self._cycle += 1
        return self._poll(sensors)

    def _poll(self, sensors: bool) -> Reading:
        left, right = self.ask(codec.encode("R")).ints(2)
        prox: tuple[int, ...] | None = None
        volts: float | None = None
        if sensors:
            prox = self.ask(codec.encode("N")).ints(12)
            (mv,) = self.ask(codec.encode("V", BATTERY_MV)).ints(1)
            volts = mv / 1000.0
        return Reading(left, right, prox, volts)

    def send_stop(self) -> None:
        try:
            self.ask(codec.encode("D", 0, 0))
        except TransportTimeout as e:
            raise DeviceTimeout(f"{self.url}: stop (D,0,0) not confirmed: {e}") from None
        self._speed_sent = (0, 0)
        self._stopped = True

    def close(self) -> None:
        try:
            if self._stopped:
                self.ask(codec.encode("L", 0, 0))
                self.released = True
        except (TransportError, ProtocolError):
            pass  # stopped and holding is safe; idling the motors is a courtesy
        finally:
            self._t.close()
