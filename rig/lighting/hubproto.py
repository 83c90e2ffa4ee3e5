"""USB hub class requests for port power, sans-IO (USB 2.0 §11.24, USB 3.x §10.16).

The same setup packets uhubctl sends (mvp/uhubctl `uhubctl.c`):

| purpose        | bmRequestType | bRequest            | wValue          | wIndex | data          |
|----------------|---------------|---------------------|-----------------|--------|---------------|
| hub descriptor | 0xA0          | 0x06 GET_DESCRIPTOR | 0x2900 / 0x2A00 | 0      | IN, 12 bytes  |
| port status    | 0xA3          | 0x00 GET_STATUS     | 0               | port   | IN, 4 bytes   |
| power on       | 0x23          | 0x03 SET_FEATURE    | 8 PORT_POWER    | port   | none          |
| power off      | 0x23          | 0x01 CLEAR_FEATURE  | 8 PORT_POWER    | port   | none          |

0x2A00 (SuperSpeed hub descriptor) is for hubs whose device descriptor says
bcdUSB ≥ 0x0300; their port-status power bit is 0x0200 instead of 0x0100.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

USB_SS_BCD = 0x0300

REQ_GET_STATUS = 0x00
REQ_CLEAR_FEATURE = 0x01
REQ_SET_FEATURE = 0x03
REQ_GET_DESCRIPTOR = 0x06

RT_HUB_CLASS_IN = 0xA0  # device-to-host | class | device (the hub itself)
RT_PORT_CLASS_IN = 0xA3  # device-to-host | class | other (a port)
RT_PORT_CLASS_OUT = 0x23  # host-to-device | class | other (a port)

DT_HUB = 0x29
DT_SS_HUB = 0x2A
FEAT_PORT_POWER = 8

PORT_STAT_CONNECTION = 0x0001
PORT_STAT_ENABLE = 0x0002
PORT_STAT_OVERCURRENT = 0x0008
PORT_STAT_POWER = 0x0100  # USB 2
SS_PORT_STAT_POWER = 0x0200  # USB 3

# 7 fixed bytes + DeviceRemovable/PortPwrCtrlMask for ≤ 7 ports; 12 covers a
# SuperSpeed descriptor too. Same buffer size uhubctl reads.
HUB_DESCRIPTOR_LENGTH = 12
HUB_DESCRIPTOR_MIN = 9

LPSM_GANGED = 0
LPSM_PER_PORT = 1


class HubProtocolError(ValueError):
    """A hub answered with bytes that are not what the class spec says."""


@dataclass(frozen=True)
class ControlRequest:
    bmRequestType: int
    bRequest: int
    wValue: int
    wIndex: int
    length: int = 0  # IN transfers: bytes to read; OUT transfers here carry no data

    @property
    def is_in(self) -> bool:
        return bool(self.bmRequestType & 0x80)


def is_usb3(bcd_usb: int) -> bool:
    return bcd_usb >= USB_SS_BCD


def get_hub_descriptor(usb3: bool) -> ControlRequest:
    dtype = DT_SS_HUB if usb3 else DT_HUB
    return ControlRequest(RT_HUB_CLASS_IN, REQ_GET_DESCRIPTOR, dtype << 8, 0, HUB_DESCRIPTOR_LENGTH)


def get_port_status(port: int) -> ControlRequest:
    _check_port(port)
    return ControlRequest(RT_PORT_CLASS_IN, REQ_GET_STATUS, 0, port, 4)


def set_port_power(port: int, on: bool) -> ControlRequest:
    _check_port(port)
    req = REQ_SET_FEATURE if on else REQ_CLEAR_FEATURE
    return ControlRequest(RT_PORT_CLASS_OUT, req, FEAT_PORT_POWER, port)


def _check_port(port: int) -> None:
    if not 1 <= port <= 255:
        raise ValueError(f"hub port {port} outside 1..255 (ports are 1-based)")


@dataclass(frozen=True)
class HubDescriptor:
    ports: int
    characteristics: int  # wHubCharacteristics

    @property
    def power_switching(self) -> int:
        """Logical power switching mode: 0 ganged, 1 per port, 2/3 none (USB 1.x/2.0)."""
        return self.characteristics & 0x3

    @property
    def per_port(self) -> bool:
        return self.power_switching == LPSM_PER_PORT

    def describe_switching(self) -> str:
        return {
            0: "ganged power switching (all ports at once)",
            1: "per-port power switching",
        }.get(self.power_switching, "no power switching")


def parse_hub_descriptor(data: bytes, usb3: bool) -> HubDescriptor:
    """d[0] bLength, d[1] type, d[2] ports, d[3..4] wHubCharacteristics (LE)."""
    if len(data) < HUB_DESCRIPTOR_MIN:
        raise HubProtocolError(
            f"hub descriptor too short: {len(data)} bytes, need {HUB_DESCRIPTOR_MIN}"
        )
    expected = DT_SS_HUB if usb3 else DT_HUB
    if data[1] != expected:
        raise HubProtocolError(f"hub descriptor type 0x{data[1]:02X}, expected 0x{expected:02X}")
    if data[0] < 7:
        raise HubProtocolError(f"hub descriptor bLength {data[0]} < 7")
    (characteristics,) = struct.unpack_from("<H", data, 3)
    return HubDescriptor(ports=data[2], characteristics=characteristics)


@dataclass(frozen=True)
class PortStatus:
    status: int  # wPortStatus
    change: int  # wPortChange
    usb3: bool

    @property
    def powered(self) -> bool:
        return bool(self.status & (SS_PORT_STAT_POWER if self.usb3 else PORT_STAT_POWER))

    @property
    def connected(self) -> bool:
        return bool(self.status & PORT_STAT_CONNECTION)

    @property
    def overcurrent(self) -> bool:
        return bool(self.status & PORT_STAT_OVERCURRENT)


def parse_port_status(data: bytes, usb3: bool) -> PortStatus:
    if len(data) != 4:
        raise HubProtocolError(f"port status is {len(data)} bytes, expected 4")
    status, change = struct.unpack("<HH", bytes(data))
    return PortStatus(status, change, usb3)
