"""E-puck2 conversations over a Transport: binary sercom (serial/Bluetooth) and Wi-Fi.

Both implement rig.robots.link.DeviceSession and run on the driver's thread.
"""

from __future__ import annotations

import time

from rig.devices import DeviceTimeout
from rig.robots.epuck2 import codec
from rig.robots.epuck2.codec import (
    AckReply,
    Actuators,
    Battery,
    Garbage,
    GetBattery,
    GetProximity,
    GetSpeeds,
    GetSteps,
    ProtocolError,
    Proximity,
    SensorsReply,
    SetActuators,
    SetSpeeds,
    WheelPair,
)
from rig.robots.link import Reading
from rig.transport import Transport, TransportTimeout
from rig.transport.stream import StreamReader


class _OneShot:
    """A request from the caller's thread, taken once by the driver's thread.
    Two counters, each written by one thread only, so no request is ever lost
    (a shared bool cleared after sending could swallow one made meanwhile)."""

    def __init__(self) -> None:
        self._requested = 0
        self._taken = 0

    def request(self) -> None:
        self._requested += 1

    def take(self) -> bool:
        if self._taken == self._requested:
            return False
        self._taken = self._requested
        return True


class SercomSession:
    """Advanced sercom v2, binary, one chain per cycle:

        [0xBC l r] [0xAF] ([0xB2] [0x9E] every `sensors_every` cycles) [0xBB] 0x00

    The trailing 0xBB (read speeds) echoes the speeds just set: the reply stream
    is unframed, so that echo is what tells a correct reply from one shifted by a
    late or lost byte. A mismatch raises ProtocolError after draining the line.
    """

    def __init__(
        self,
        transport: Transport,
        reply_timeout_s: float = 0.5,
        handshake_timeout_s: float = 3.0,
        sensors_every: int = 10,
    ) -> None:
        self.url = transport.url
        self._t = transport
        self._r = StreamReader(transport)
        self._reply_timeout_s = reply_timeout_s
        self._handshake_timeout_s = handshake_timeout_s
        self._sensors_every = sensors_every
        self._cycle = 0
        self._calibration = _OneShot()
        self.version = ""

    def request_calibration(self) -> None:
        """Calibrate the IR sensors once (the bit is sent in one block, then cleared)."""
        self._calibration.request()

    def handshake(self) -> Reading:
        self._r.drain(quiet_s=0.05, max_s=0.5)  # a banner printed before we connected
        self._t.write(codec.RESYNC + b"V\r")
        deadline = time.monotonic() + self._handshake_timeout_s
        seen = bytearray()
        while True:
            left = deadline - time.monotonic()
            try:
                line = self._r.read_until(b"\n", max(0.0, left), max_bytes=512)
            except TransportTimeout:
                hint = f" (it sent: {bytes(seen[-80:])!r})" if seen else ""
                raise DeviceTimeout(
                    f"{self.url}: no answer to 'V' in {self._handshake_timeout_s:.3g} s: is it "
                    f"an e-puck2 with selector 3 (Bluetooth sercom)?{hint}"
                ) from None
            seen += line
            # Skip the banner and the "z,Command not found" our resync bytes may cause.
            if line.lstrip(b"\x0c\x07").startswith(b"v,"):
                self.version = line.strip().decode("ascii", "replace")[2:]
                break
        self._r.drain(quiet_s=0.05, max_s=0.5)  # "HW version: ..." follows
        reading = self._poll(0, 0, sensors=True)
        self._cycle = 1
        return reading

    def exchange(self, left: int, right: int) -> Reading | None:
        sensors = self._cycle % self._sensors_every == 0
        self._cycle += 1
        return self._poll(left, right, sensors)

    def _poll(self, left: int, right: int, sensors: bool) -> Reading:
        if self._calibration.take():
            # The one-shot calibrate bit lives only in the full actuator block; it is
            # sent in this one block and never again until asked.
            setter: SetSpeeds | SetActuators = SetActuators(
                Actuators(left=left, right=right, calibrate_ir=True)
            )
        else:
            setter = SetSpeeds(left, right)
        readers: list[codec.Command] = [GetSteps()]
        if sensors:
            readers += [GetProximity(), GetBattery()]
        chain = [setter, *readers, GetSpeeds()]
        self._r.discard()
        self._t.write(codec.encode_chain(chain))
        try:
            data = self._r.read_exactly(codec.chain_reply_size(chain), self._reply_timeout_s)
        except TransportTimeout:
            self._r.drain(quiet_s=0.05, max_s=0.3)  # a late reply must not shift the next
            raise
        replies = codec.decode_chain_reply(chain, data)
        echo = replies[-1]
        assert isinstance(echo, WheelPair)
        if (echo.left, echo.right) != (left, right):
            self._r.drain(quiet_s=0.05, max_s=0.3)
            raise ProtocolError(
                f"{self.url}: reply out of step (speeds echoed {echo.left},{echo.right}, "
                f"sent {left},{right}; bytes {data.hex(' ')})"
            )
        steps = replies[0]
        assert isinstance(steps, WheelPair)
        prox: tuple[int, ...] | None = None
        volts: float | None = None
        if sensors:
            p, b = replies[1], replies[2]
            assert isinstance(p, Proximity) and isinstance(b, Battery)
            prox, volts = p.values, b.volts
        return Reading(steps.left, steps.right, prox, volts)

    def send_stop(self) -> None:
        chain: list[codec.Command] = [SetSpeeds(0, 0), GetSpeeds()]
        last: Exception | None = None
        for _ in range(2):  # once more after a drain, in case a stale reply was in the way
            self._r.discard()
            self._t.write(codec.encode_chain(chain))
            try:
                echo = GetSpeeds().decode(self._r.read_exactly(4, self._reply_timeout_s))
            except TransportTimeout as e:
                last = e
                self._r.drain(quiet_s=0.05, max_s=0.3)
                continue
            if (echo.left, echo.right) == (0, 0):
                return
            last = ProtocolError(f"{self.url}: stop echoed speeds {echo.left},{echo.right}")
            self._r.drain(quiet_s=0.05, max_s=0.3)
        raise DeviceTimeout(f"{self.url}: stop not confirmed: {last}")

    def close(self) -> None:
        self._t.close()


class WifiSession:
    """21-byte packets, one reply each, with the robot's quirks handled:

    - it sends nothing until it got a valid packet, so the handshake is a packet;
    - replies can stall for seconds, so up to `max_in_flight` packets may be
      unanswered: a changed command (a stop!) is sent at once, not after the stall;
    - if five or more packets queue, it keeps only the newest and the others are
      never answered, so after `resend_after_s` without a reply the in-flight count
      is forgotten and polling starts over.
    """

    def __init__(
        self,
        transport: Transport,
        wait_s: float = 0.02,
        handshake_timeout_s: float = 3.0,
        max_in_flight: int = 3,
        resend_after_s: float = 1.0,
    ) -> None:
        self.url = transport.url
        self._t = transport
        self._wait_s = wait_s
        self._handshake_timeout_s = handshake_timeout_s
        self._max_in_flight = max_in_flight
        self._resend_after_s = resend_after_s
        self._parser = codec.WifiReplyParser()
        self._in_flight = 0
        self._last_sent: tuple[int, int] | None = None
        self._last_progress = time.monotonic()
        self._calibration = _OneShot()
        self.garbage_bytes = 0

    def request_calibration(self) -> None:
        self._calibration.request()

    def _send(self, left: int, right: int, sensors: bool = True) -> None:
        # One shot: the bit rides in exactly one packet, then is clear again.
        block = Actuators(left=left, right=right, calibrate_ir=self._calibration.take())
        self._t.write(codec.encode_wifi_packet(block, sensors=sensors))
        self._in_flight += 1
        self._last_sent = (left, right)

    def _receive(self, timeout_s: float) -> list[codec.WifiEvent]:
        events = self._parser.feed(self._t.read(65536, timeout_s))
        for ev in events:
            if isinstance(ev, Garbage):
                self.garbage_bytes += len(ev.data)
            else:
                self._in_flight = max(0, self._in_flight - 1)
                self._last_progress = time.monotonic()
        return events

    def handshake(self) -> Reading:
        self._send(0, 0)
        deadline = time.monotonic() + self._handshake_timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                events = self._receive(max(0.0, left))
            except TransportTimeout:
                raise DeviceTimeout(
                    f"{self.url}: no reply to a command packet in {self._handshake_timeout_s:.3g}"
                    " s: is it an e-puck2 with selector 15 (Wi-Fi)?"
                ) from None
            for ev in events:
                if isinstance(ev, Garbage):
                    raise ProtocolError(
                        f"{self.url}: not an e-puck2 Wi-Fi reply: {ev.data[:16].hex(' ')}"
                    )
                if isinstance(ev, SensorsReply):
                    return _reading(ev)

    def exchange(self, left: int, right: int) -> Reading | None:
        now = time.monotonic()
        if self._in_flight and now - self._last_progress > self._resend_after_s:
            self._in_flight = 0  # those were dropped by the robot's queue: start over
            self._last_progress = now
        changed = (left, right) != self._last_sent
        if self._in_flight == 0 or (changed and self._in_flight < self._max_in_flight):
            self._send(left, right)
        elif changed and (left, right) == (0, 0):
            self._send(0, 0)  # a stop goes out even past the in-flight cap
        try:
            events = self._receive(self._wait_s)
        except TransportTimeout:
            return None
        reading: Reading | None = None
        for ev in events:
            if isinstance(ev, SensorsReply):
                reading = _reading(ev)  # the newest wins
            elif isinstance(ev, Garbage) and reading is None:
                raise ProtocolError(f"{self.url}: unexpected bytes {ev.data[:16].hex(' ')}")
        return reading

    def send_stop(self) -> None:
        self._send(0, 0, sensors=False)
        deadline = time.monotonic() + self._handshake_timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                events = self._receive(max(0.0, left))
            except TransportTimeout:
                raise DeviceTimeout(f"{self.url}: stop not acknowledged") from None
            if any(isinstance(ev, AckReply) for ev in events):
                return

    def close(self) -> None:
        self._t.close()


def _reading(ev: SensorsReply) -> Reading:
    b = ev.block
    return Reading(b.steps.left, b.steps.right, b.proximity, b.battery_volts)
