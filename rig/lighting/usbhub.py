"""White and UV lights on the ports of a USB hub with per-port power switching.

URL forms (also see `rig.lighting.open_lights`):

    usbhub://1-2.3        the hub at bus 1, port path 2.3 (uhubctl's location form;
                          `lsusb -t` or `uhubctl` show it)
    usbhub://05e3:0608    the one hub with this VID:PID (hex); refused if several match
    ...?verify=1          read each port's status back after switching it

A USB3 hub is two devices, a USB2 half on the high-speed bus and a USB3 half on
the SuperSpeed bus, at the same port path; give either location and both halves
are switched (a port is unpowered only when it is off on both). The companion is
the hub of the other kind with the same vendor ID at the same port path on
another bus: uhubctl's rule, restricted to the exact path match it prefers,
because a guessed companion could switch someone else's hub.

What is sent (exact setup packets in `rig.lighting.hubproto`): one hub descriptor
read per half at open (a hub whose descriptor does not say per-port switching,
wHubCharacteristics & 3 != 1, is refused with the reason), then one
SET_FEATURE/CLEAR_FEATURE(PORT_POWER) per port and half per change. pyusb talks
to the hub's endpoint 0 with class requests to "other" (ports) or the device: no
interface claim and no driver detach are needed, and `set_configuration()` is
never called (it would drop every device on the hub). One handle per half is
opened and kept until `close()`.

Timestamps: `clock.now()` right after each transfer is logged (`log`), and
`set()` returns a LightSwitch stamped after its last transfer. The LEDs change
some time later (VBUS rise/fall, `lights.latency_ms`; USB3 hubs can take
~150 ms to drop VBUS, uhubctl waits that long); and many hubs switch data but not
VBUS. The request being acknowledged proves neither, so the sweep must check
frames (brightness), as the hardware notes say.
"""

from __future__ import annotations

import errno
import re
from collections import deque
from dataclasses import dataclass
from typing import Any

from rig.clock import Clock
from rig.devices import DeviceError, DeviceTimeout, Light, LightSwitch
from rig.lighting import hubproto as hp

CTRL_TIMEOUT_MS = 1000

_LOCATION = re.compile(r"(\d+)-(\d+(?:\.\d+)*)")
_VIDPID = re.compile(r"([0-9a-fA-F]{4}):([0-9a-fA-F]{4})")


@dataclass(frozen=True)
class HubSelector:
    bus: int | None = None
    ports: tuple[int, ...] | None = None
    vid: int | None = None
    pid: int | None = None

    def __str__(self) -> str:
        if self.bus is not None:
            return f"{self.bus}-{'.'.join(map(str, self.ports or ()))}"
        return f"{self.vid:04x}:{self.pid:04x}"


def parse_selector(text: str) -> HubSelector:
    """`1-2.3` (bus 1, port path 2.3) or `05e3:0608` (VID:PID)."""
    if m := _LOCATION.fullmatch(text):
        return HubSelector(bus=int(m.group(1)), ports=tuple(int(p) for p in m.group(2).split(".")))
    if m := _VIDPID.fullmatch(text):
        return HubSelector(vid=int(m.group(1), 16), pid=int(m.group(2), 16))
    raise ValueError(
        f"{text!r} is neither a hub location like 1-2.3 (bus-port.port) "
        "nor a VID:PID like 05e3:0608"
    )


def location_of(dev: Any) -> str:
    ports = tuple(dev.port_numbers or ())
    return f"{dev.bus}-{'.'.join(map(str, ports))}" if ports else f"{dev.bus}"


def describe(dev: Any) -> str:
    usb = "USB3" if hp.is_usb3(dev.bcdUSB) else "USB2"
    return f"{location_of(dev)} [{dev.idVendor:04x}:{dev.idProduct:04x} {usb}]"


@dataclass
class _Half:
    """One USB device of a hub (a USB2 hub, or one half of a USB3 hub)."""

    dev: Any
    usb3: bool
    descriptor: hp.HubDescriptor
    location: str


@dataclass(frozen=True)
class SwitchRecord:
    t: float  # clock.now() right after the transfer completed
    location: str
    port: int
    on: bool


class UsbHub:
    """One physical hub: its USB2 half, and its USB3 half if it has one."""

    def __init__(self, halves: list[_Half], url: str, clock: Clock) -> None:
        self.halves = halves
        self.url = url
        self._clock = clock
        self.ports = min(h.descriptor.ports for h in halves)
        self.log: deque[SwitchRecord] = deque(maxlen=10_000)

    @property
    def location(self) -> str:
        return " + ".join(h.location for h in self.halves)

    def set_power(self, port: int, on: bool) -> float:
        """Switch one port on every half; returns the time after the last transfer."""
        self._check_port(port)
        req = hp.set_port_power(port, on)
        t = self._clock.now()
        for h in self.halves:
            self._transfer(h, req)
            t = self._clock.now()
            self.log.append(SwitchRecord(t, h.location, port, on))
        return t

    def port_powered(self, port: int) -> bool:
        """Read back: powered if any half reports power (VBUS is shared)."""
        self._check_port(port)
        req = hp.get_port_status(port)
        return any(
            hp.parse_port_status(self._transfer(h, req), h.usb3).powered for h in self.halves
        )

    def port_status(self, port: int) -> list[hp.PortStatus]:
        self._check_port(port)
        req = hp.get_port_status(port)
        return [hp.parse_port_status(self._transfer(h, req), h.usb3) for h in self.halves]

    def close(self) -> None:
        import usb.util

        for h in self.halves:
            usb.util.dispose_resources(h.dev)

    def _check_port(self, port: int) -> None:
        if not 1 <= port <= self.ports:
            raise DeviceError(
                f"lights {self.url}: hub {self.location} has ports 1..{self.ports}, not {port}"
            )

    def _transfer(self, h: _Half, req: hp.ControlRequest) -> bytes:
        return transfer(h.dev, req, self.url)


def transfer(dev: Any, req: hp.ControlRequest, url: str) -> bytes:
    import usb.core

    try:
        out = dev.ctrl_transfer(
            req.bmRequestType,
            req.bRequest,
            req.wValue,
            req.wIndex,
            req.length if req.is_in else None,
            CTRL_TIMEOUT_MS,
        )
    except usb.core.USBTimeoutError as e:
        raise DeviceTimeout(f"lights {url}: hub {location_of(dev)} did not answer: {e}") from e
    except usb.core.USBError as e:
        raise DeviceError(f"lights {url}: hub {location_of(dev)}: {_usb_reason(e)}") from e
    return bytes(out) if req.is_in else b""


def _usb_reason(e: Exception) -> str:
    code = getattr(e, "errno", None)
    if code == errno.EACCES:
        return (
            f"permission denied ({e}); `rig setup udev --config RIG.toml --install` writes "
            "a udev rule for the hub (or run as root)"
        )
    if code == errno.ENODEV:
        return f"the hub is gone (unplugged?) ({e})"
    if code == errno.EPIPE:
        return f"the hub refused the request (stall) ({e})"
    return str(e)


def find_hub(selector: HubSelector, url: str, clock: Clock, backend: Any = None) -> UsbHub:
    """Select, open and check a hub (both halves of a USB3 hub)."""
    import usb.core

    try:
        hubs = list(usb.core.find(find_all=True, bDeviceClass=9, backend=backend))
    except usb.core.NoBackendError as e:
        raise DeviceError(
            f"lights {url}: no libusb backend for pyusb ({e}); install libusb-1.0"
        ) from e
    except usb.core.USBError as e:
        raise DeviceError(f"lights {url}: cannot list USB devices: {_usb_reason(e)}") from e
    found = ", ".join(describe(d) for d in hubs) or "none"
    if selector.bus is not None:
        matches = [
            d
            for d in hubs
            if d.bus == selector.bus and tuple(d.port_numbers or ()) == selector.ports
        ]
    else:
        matches = [d for d in hubs if (d.idVendor, d.idProduct) == (selector.vid, selector.pid)]
        # Both halves of one USB3 hub may share a VID:PID: that is still one hub.
        phys = {tuple(d.port_numbers or ()) for d in matches}
        if len(phys) > 1:
            raise DeviceError(
                f"lights {url}: {len(matches)} hubs match {selector} "
                f"({', '.join(describe(d) for d in matches)}); select one by location"
            )
        matches = matches[:1]
    if not matches:
        raise DeviceError(f"lights {url}: no USB hub at {selector} (hubs found: {found})")
    dev = matches[0]
    halves = [_open_half(dev, url)]
    companion = _companion(dev, hubs)
    if companion is not None:
        halves.append(_open_half(companion, url))
    halves.sort(key=lambda h: h.usb3)  # USB2 half first
    return UsbHub(halves, url, clock)


def _companion(dev: Any, hubs: list[Any]) -> Any | None:
    usb3 = hp.is_usb3(dev.bcdUSB)
    path = tuple(dev.port_numbers or ())
    for other in hubs:
        if other is dev or other.bus == dev.bus or hp.is_usb3(other.bcdUSB) == usb3:
            continue
        if other.idVendor == dev.idVendor and tuple(other.port_numbers or ()) == path and path:
            return other
    return None


def _open_half(dev: Any, url: str) -> _Half:
    usb3 = hp.is_usb3(dev.bcdUSB)
    raw = transfer(dev, hp.get_hub_descriptor(usb3), url)
    try:
        desc = hp.parse_hub_descriptor(raw, usb3)
    except hp.HubProtocolError as e:
        raise DeviceError(f"lights {url}: hub {describe(dev)}: {e}") from e
    if not desc.per_port:
        raise DeviceError(
            f"lights {url}: hub {describe(dev)} has {desc.describe_switching()} "
            f"(hub descriptor wHubCharacteristics & 3 = {desc.power_switching}, per-port needs 1): "
            "it cannot switch the white and UV lights separately; use a hub with per-port "
            "power switching (uhubctl's README lists known ones)"
        )
    return _Half(dev=dev, usb3=usb3, descriptor=desc, location=location_of(dev))


class UsbHubLights:
    """`Lights` on two ports of a `UsbHub`.

    `set()` switches the port that must go dark first, then the one that must
    light: a short dark gap rather than a moment with both lit (a frame under
    both lights is unusable, and both LED strings at once may exceed the hub's
    power budget). Only ports whose state changes are switched, after the
    first `set()`, which switches both.
    """

    def __init__(
        self,
        hub: UsbHub,
        white_port: int,
        uv_port: int,
        clock: Clock,
        *,
        verify: bool = False,
        initial: Light | None = Light.OFF,
    ) -> None:
        if white_port == uv_port:
            raise DeviceError(f"lights {hub.url}: white and UV share port {white_port}")
        for name, port in (("white", white_port), ("uv", uv_port)):
            if not 1 <= port <= hub.ports:
                raise DeviceError(
                    f"lights {hub.url}: {name}_port {port} outside the hub's ports 1..{hub.ports}"
                )
        self.hub = hub
        self.url = hub.url
        self.white_port = white_port
        self.uv_port = uv_port
        self.verify = verify
        self._clock = clock
        self._state: dict[int, bool] | None = None  # our belief per port, None = unknown
        self._current: Light | None = None
        self._closed = False
        if initial is not None:
            self.set(initial)

    def set(self, light: Light) -> LightSwitch:
        light = Light(light)
        want = {self.white_port: light == Light.WHITE, self.uv_port: light == Light.UV}
        have = self._state or {}
        offs = [p for p, on in want.items() if not on and have.get(p) is not False]
        ons = [p for p, on in want.items() if on and have.get(p) is not True]
        t = self._clock.now()
        state = dict(have)
        for port in offs + ons:
            t = self.hub.set_power(port, want[port])
            state[port] = want[port]
            self._state = state  # if a later transfer fails, what did succeed is known
        if self.verify:
            self._verify(want)
        self._state = dict(want)
        self._current = light
        return LightSwitch(t=t, light=light)

    def current(self) -> Light:
        if self._current is not None:
            return self._current
        white = self.hub.port_powered(self.white_port)
        uv = self.hub.port_powered(self.uv_port)
        if white and uv:
            raise DeviceError(f"lights {self.url}: white and UV ports are both powered")
        return Light.WHITE if white else Light.UV if uv else Light.OFF

    def port_power(self) -> dict[str, bool]:
        """Read back from the hub (not our belief)."""
        return {
            "white": self.hub.port_powered(self.white_port),
            "uv": self.hub.port_powered(self.uv_port),
        }

    def close(self) -> None:
        """Switches both lights off first, then releases the hub."""
        if self._closed:
            return
        self._closed = True
        try:
            self._state = None  # switch both, whatever we believe
            self.set(Light.OFF)
        finally:
            self.hub.close()

    def release(self) -> None:
        """Let go of the hub without switching anything: for `rig lights white`,
        which must leave the light on after it exits. Not the safe exit path."""
        if not self._closed:
            self._closed = True
            self.hub.close()

    def _verify(self, want: dict[int, bool]) -> None:
        for port, on in want.items():
            if self.hub.port_powered(port) != on:
                name = "white" if port == self.white_port else "uv"
                raise DeviceError(
                    f"lights {self.url}: hub {self.hub.location} reports the {name} port {port} "
                    f"{'unpowered' if on else 'still powered'} after switching it "
                    f"{'on' if on else 'off'}"
                )
