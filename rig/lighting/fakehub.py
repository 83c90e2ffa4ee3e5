"""A fake pyusb backend with switchable hubs, for tests, `rig lights --fake` and
`rig emulate`.

`FakeUsbBackend` is a real `usb.backend.IBackend`: `usb.core.find(backend=...)`
enumerates its devices and `Device.ctrl_transfer` reaches `ctrl_transfer` below
through pyusb's own code, so the driver runs unchanged. Every control transfer
is recorded with its setup packet; hubs answer hub class requests the way the
USB 2.0/3.x specs say, with port power state behind them:

- per-port hubs switch one port per SET/CLEAR_FEATURE(PORT_POWER);
- ganged hubs (wHubCharacteristics & 3 = 0) switch every port at once;
- hubs without switching (& 3 = 2) accept the request and change nothing;
- a USB3 hub is two devices, a USB2 half (bcdUSB 0x0210, high-speed bus) and a
  USB3 half (bcdUSB 0x0300, SuperSpeed bus) at the same port path; VBUS of a port
  is off only when both halves have it off;
- `lies=True`: the status bits follow the requests but VBUS never drops (the
  "switches data but not power" hubs the hardware notes warn about).

Vendor ID 0x1209 with PIDs 0x0001-0x0004 are pid.codes' test IDs, so a fake is
never confused with a real product. pyusb is imported lazily.
"""

from __future__ import annotations

import errno
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from rig.lighting import hubproto as hp

FAKE_VID = 0x1209


@dataclass
class FakeHub:
    bus: int
    port_numbers: tuple[int, ...]
    id_product: int
    ports: int = 4
    bcd_usb: int = 0x0200
    switching: int = hp.LPSM_PER_PORT  # wHubCharacteristics & 3
    id_vendor: int = FAKE_VID
    address: int = 0
    lies: bool = False
    connected: set[int] = field(default_factory=set)  # ports with something plugged in
    peer: FakeHub | None = field(default=None, repr=False)  # the other half of a USB3 hub
    power: list[bool] = field(default_factory=list)  # index 0 = port 1
    gone: bool = False
    # called after every power request: what is plugged into the ports (an emulated
    # LED string seen by an emulated camera, rig.lighting.emulated_leds) watches VBUS
    watchers: list[Callable[[FakeHub], None]] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        if not self.power:
            # The kernel powers every port when it configures a hub.
            self.power = [True] * self.ports

    @property
    def usb3(self) -> bool:
        return hp.is_usb3(self.bcd_usb)

    @property
    def location(self) -> str:
        if not self.port_numbers:
            return str(self.bus)  # a root hub
        return f"{self.bus}-{'.'.join(map(str, self.port_numbers))}"

    def vbus(self, port: int) -> bool:
        """Is the LED on this port lit? (physical truth, not what the hub reports)"""
        if self.lies or self.switching not in (hp.LPSM_GANGED, hp.LPSM_PER_PORT):
            return True
        own = self.power[port - 1]
        if self.peer is not None and port <= self.peer.ports:
            return own or self.peer.power[port - 1]
        return own

    def descriptor(self) -> bytes:
        chars = self.switching | 0x0008  # per-port over-current protection
        if self.usb3:
            # SuperSpeed hub descriptor: 12 bytes (USB 3.2 table 10-3)
            return bytes(
                [12, hp.DT_SS_HUB, self.ports, chars & 0xFF, chars >> 8, 50, 0, 0, 0, 0, 0, 0]
            )
        # USB 2.0 hub descriptor for ≤ 7 ports: 9 bytes (USB 2.0 table 11-13)
        return bytes([9, hp.DT_HUB, self.ports, chars & 0xFF, chars >> 8, 50, 100, 0, 0xFF])

    def port_status(self, port: int) -> bytes:
        on = self.power[port - 1]
        status = 0
        if self.usb3:
            if on:
                status |= hp.SS_PORT_STAT_POWER
                # link state: U0 with a device, Rx.Detect (5) without
                status |= (0 << 5) if port in self.connected else (5 << 5)
            else:
                status |= 4 << 5  # SS.Disabled
        elif on:
            status |= hp.PORT_STAT_POWER
        if on and port in self.connected:
            status |= hp.PORT_STAT_CONNECTION | hp.PORT_STAT_ENABLE
        return status.to_bytes(2, "little") + (0).to_bytes(2, "little")

    def set_power(self, port: int, on: bool) -> None:
        if self.switching == hp.LPSM_GANGED:
            self.power = [on] * self.ports
        elif self.switching == hp.LPSM_PER_PORT:
            self.power[port - 1] = on
        # 2/3: no switching; the request is accepted and nothing happens
        for watch in self.watchers:
            watch(self)


@dataclass(frozen=True)
class Transfer:
    t: float
    bus: int
    address: int
    location: str
    bmRequestType: int
    bRequest: int
    wValue: int
    wIndex: int
    data: bytes  # OUT: sent bytes; IN: the bytes returned

    @property
    def setup(self) -> tuple[int, int, int, int]:
        return (self.bmRequestType, self.bRequest, self.wValue, self.wIndex)


@dataclass
class _Descriptor:
    """What pyusb's Device reads from `get_device_descriptor`."""

    bLength: int
    bDescriptorType: int
    bcdUSB: int
    bDeviceClass: int
    bDeviceSubClass: int
    bDeviceProtocol: int
    bMaxPacketSize0: int
    idVendor: int
    idProduct: int
    bcdDevice: int
    iManufacturer: int
    iProduct: int
    iSerialNumber: int
    bNumConfigurations: int
    address: int
    bus: int
    port_number: int | None
    port_numbers: tuple[int, ...]
    speed: int


def _usb_error(message: str, code: int) -> Exception:
    import usb.core

    return usb.core.USBError(message, error_code=-code, errno=code)


def _backend_base() -> type:
    import usb.backend

    return usb.backend.IBackend


def make_backend(
    hubs: list[FakeHub], latency_s: float = 0.0, now: Callable[[], float] | None = None
) -> Any:
    """A FakeUsbBackend over `hubs` (see `default_hubs()`)."""
    return _backend_class()(hubs, latency_s=latency_s, now=now)


_CLASS: type | None = None


def _backend_class() -> type:
    # The subclass is built on first use so importing this module never imports usb.
    global _CLASS
    if _CLASS is None:
        _CLASS = type("FakeUsbBackend", (_FakeBackendMixin, _backend_base()), {})
    return _CLASS


class _FakeBackendMixin:
    def __init__(
        self, hubs: list[FakeHub], latency_s: float = 0.0, now: Callable[[], float] | None = None
    ) -> None:
        self.hubs = hubs
        self.latency_s = latency_s  # added to every transfer, to model bus time
        self.now = now or time.monotonic
        self.transfers: list[Transfer] = []
        self.opened: list[FakeHub] = []
        self.closed: list[FakeHub] = []
        self.set_configuration_calls = 0
        self.fail_open: int | None = None  # errno to raise on open (e.g. EACCES)
        self._lock = threading.Lock()
        for i, h in enumerate(hubs):
            if not h.address:
                h.address = 10 + i

    # --- enumeration --------------------------------------------------------------------

    def enumerate_devices(self) -> Iterator[FakeHub]:
        return iter([h for h in self.hubs if not h.gone])

    def get_device_descriptor(self, dev: FakeHub) -> _Descriptor:
        import usb.util

        return _Descriptor(
            bLength=18,
            bDescriptorType=1,
            bcdUSB=dev.bcd_usb,
            bDeviceClass=9,  # hub
            bDeviceSubClass=0,
            bDeviceProtocol=3 if dev.usb3 else 1,
            bMaxPacketSize0=9 if dev.usb3 else 64,
            idVendor=dev.id_vendor,
            idProduct=dev.id_product,
            bcdDevice=0x0100,
            iManufacturer=0,
            iProduct=0,
            iSerialNumber=0,
            bNumConfigurations=1,
            address=dev.address,
            bus=dev.bus,
            port_number=dev.port_numbers[-1] if dev.port_numbers else None,
            port_numbers=dev.port_numbers,
            speed=usb.util.SPEED_SUPER if dev.usb3 else usb.util.SPEED_HIGH,
        )

    def get_parent(self, dev: FakeHub) -> None:
        return None

    # --- handles ------------------------------------------------------------------------------

    def open_device(self, dev: FakeHub) -> FakeHub:
        if self.fail_open is not None:
            raise _usb_error("Access denied (insufficient permissions)", self.fail_open)
        if dev.gone:
            raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)
        self.opened.append(dev)
        return dev

    def close_device(self, handle: FakeHub) -> None:
        self.closed.append(handle)

    def set_configuration(self, handle: FakeHub, config_value: int) -> None:
        # A hub with children must never be re-configured: it would drop them all.
        self.set_configuration_calls += 1
        raise _usb_error("fake hub: set_configuration() must never be called", errno.EBUSY)

    def get_configuration(self, handle: FakeHub) -> int:
        return 1

    # --- control transfers --------------------------------------------------------------------

    def ctrl_transfer(
        self,
        handle: FakeHub,
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: Any,
        timeout: int,
    ) -> int:
        hub = handle
        if self.latency_s > 0:
            time.sleep(self.latency_s)
        with self._lock:
            if hub.gone:
                raise _usb_error("No such device (it may have been disconnected)", errno.ENODEV)
            reply = self._answer(hub, bmRequestType, bRequest, wValue, wIndex, len(data))
            if bmRequestType & 0x80:
                n = min(len(reply), len(data))
                data[:n] = type(data)("B", reply[:n])
                payload = bytes(reply[:n])
                result = n
            else:
                payload = bytes(data)
                result = len(data)
            record = Transfer(
                t=self.now(),
                bus=hub.bus,
                address=hub.address,
                location=hub.location,
                bmRequestType=bmRequestType,
                bRequest=bRequest,
                wValue=wValue,
                wIndex=wIndex,
                data=payload,
            )
            self.transfers.append(record)
        return result

    def _answer(self, hub: FakeHub, rt: int, req: int, value: int, index: int, n: int) -> bytes:
        stall = _usb_error("Pipe error", errno.EPIPE)
        if rt == hp.RT_HUB_CLASS_IN and req == hp.REQ_GET_DESCRIPTOR:
            if value != (hp.DT_SS_HUB if hub.usb3 else hp.DT_HUB) << 8 or index != 0:
                raise stall
            return hub.descriptor()
        if rt == hp.RT_PORT_CLASS_IN and req == hp.REQ_GET_STATUS:
            if value != 0 or not 1 <= index <= hub.ports or n != 4:
                raise stall
            return hub.port_status(index)
        if rt == hp.RT_PORT_CLASS_OUT and req in (hp.REQ_SET_FEATURE, hp.REQ_CLEAR_FEATURE):
            if value != hp.FEAT_PORT_POWER or not 1 <= index <= hub.ports or n != 0:
                raise stall
            hub.set_power(index, req == hp.REQ_SET_FEATURE)
            return b""
        raise stall

    # --- helpers for tests ------------------------------------------------------------------------

    def power_transfers(self) -> list[tuple[str, int, int, int, int]]:
        """(location, bmRequestType, bRequest, wValue, wIndex) of every power switch."""
        return [
            (t.location, *t.setup)
            for t in self.transfers
            if t.bmRequestType == hp.RT_PORT_CLASS_OUT
        ]

    def hub(self, location: str) -> FakeHub:
        for h in self.hubs:
            if h.location == location:
                return h
        raise KeyError(location)

    def unplug(self, location: str) -> None:
        self.hub(location).gone = True


def usb3_pair(location_ports: tuple[int, ...], usb2_bus: int, usb3_bus: int) -> list[FakeHub]:
    """The two halves of one physical USB3 hub."""
    h2 = FakeHub(usb2_bus, location_ports, id_product=0x0003, bcd_usb=0x0210)
    h3 = FakeHub(usb3_bus, location_ports, id_product=0x0004, bcd_usb=0x0300)
    h2.peer, h3.peer = h3, h2
    return [h2, h3]


def default_hubs() -> list[FakeHub]:
    """The fake rig's USB tree: bus 1 is high-speed, bus 2 SuperSpeed.

    1-1        1209:0001 USB2, 4 ports, per-port switching (the lights hub)
    1-2        1209:0002 USB2, 4 ports, ganged
    1-3 / 2-3  1209:0003 + 1209:0004, one USB3 hub, per-port on both halves
    1-4        1209:0005 USB2, no power switching
    root hubs  1d6b:0002 on bus 1 and 1d6b:0003 on bus 2 (Linux's)
    """
    root2 = FakeHub(1, (), id_product=0x0002, id_vendor=0x1D6B, ports=4, switching=0)
    root3 = FakeHub(2, (), id_product=0x0003, id_vendor=0x1D6B, ports=4, bcd_usb=0x0300)
    lights = FakeHub(1, (1,), id_product=0x0001, connected={1, 2})
    ganged = FakeHub(1, (2,), id_product=0x0002, switching=hp.LPSM_GANGED, connected={1, 2})
    none = FakeHub(1, (4,), id_product=0x0005, switching=2)
    return [root2, root3, lights, ganged, *usb3_pair((3,), 1, 2), none]
