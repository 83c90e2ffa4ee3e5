"""The USB hub lights through pyusb's own usb.core with the fake backend: the exact
setup packets (bmRequestType, bRequest, wValue, wIndex) uhubctl would send."""

from __future__ import annotations

import contextlib
import errno

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.clock import SimClock
from rig.config import LightsConfig
from rig.devices import DeviceError, Light, Lights
from rig.lighting import hubproto as hp
from rig.lighting import open_lights
from rig.lighting.fakehub import FakeHub, default_hubs, make_backend
from rig.lighting.usbhub import parse_selector

GET_DESC_USB2 = (0xA0, 0x06, 0x2900, 0)
GET_DESC_USB3 = (0xA0, 0x06, 0x2A00, 0)


def on(port: int) -> tuple[int, int, int, int]:
    return (0x23, 0x03, 8, port)


def off(port: int) -> tuple[int, int, int, int]:
    return (0x23, 0x01, 8, port)


def status(port: int) -> tuple[int, int, int, int]:
    return (0xA3, 0x00, 0, port)


class TickClock(SimClock):
    """Every now() is 1 ms later, so per-transfer stamps are distinct and ordered."""

    def now(self) -> float:
        self.sleep(0.001)
        return super().now()


def open_fake(url: str = "fakehub://1-1", **kw: object):  # type: ignore[no-untyped-def]
    backend = make_backend(default_hubs())
    cfg = LightsConfig(url=url, white_port=1, uv_port=2)
    lights = open_lights(cfg, TickClock(), backend=backend, **kw)  # type: ignore[arg-type]
    return lights, backend


def setups(backend) -> list[tuple[int, int, int, int]]:  # type: ignore[no-untyped-def]
    return [t.setup for t in backend.transfers]


def test_requests_are_the_documented_setup_packets() -> None:
    assert hp.get_hub_descriptor(usb3=False) == hp.ControlRequest(0xA0, 0x06, 0x2900, 0, 12)
    assert hp.get_hub_descriptor(usb3=True) == hp.ControlRequest(0xA0, 0x06, 0x2A00, 0, 12)
    assert hp.get_port_status(3) == hp.ControlRequest(0xA3, 0x00, 0, 3, 4)
    assert hp.set_port_power(2, True) == hp.ControlRequest(0x23, 0x03, 8, 2)
    assert hp.set_port_power(2, False) == hp.ControlRequest(0x23, 0x01, 8, 2)
    with pytest.raises(ValueError):
        hp.set_port_power(0, True)


def test_descriptor_and_status_parsing_vectors() -> None:
    # USB 2.0 table 11-13: bLength 9, type 0x29, 4 ports, wHubCharacteristics 0x0009
    d = hp.parse_hub_descriptor(bytes([9, 0x29, 4, 0x09, 0x00, 50, 100, 0, 0xFF]), usb3=False)
    assert (d.ports, d.power_switching, d.per_port) == (4, 1, True)
    g = hp.parse_hub_descriptor(bytes([9, 0x29, 7, 0x00, 0x00, 50, 100, 0, 0xFF]), usb3=False)
    assert (g.ports, g.power_switching, g.per_port) == (7, 0, False)
    with pytest.raises(hp.HubProtocolError, match="too short"):
        hp.parse_hub_descriptor(bytes([9, 0x29, 4]), usb3=False)
    with pytest.raises(hp.HubProtocolError, match="type 0x29, expected 0x2A"):
        hp.parse_hub_descriptor(bytes([9, 0x29, 4, 1, 0, 0, 0, 0, 0]), usb3=True)
    # wPortStatus LE: USB2 power is 0x0100, USB3 power is 0x0200
    assert hp.parse_port_status(bytes([0x03, 0x01, 0, 0]), usb3=False).powered
    assert hp.parse_port_status(bytes([0x03, 0x01, 0, 0]), usb3=False).connected
    assert not hp.parse_port_status(bytes([0x00, 0x02, 0, 0]), usb3=False).powered
    assert hp.parse_port_status(bytes([0xA0, 0x02, 0, 0]), usb3=True).powered
    assert not hp.parse_port_status(bytes([0x00, 0x01, 0, 0]), usb3=True).powered


@given(st.binary(max_size=40), st.booleans())
def test_hub_parsers_fail_clearly_on_random_bytes(data: bytes, usb3: bool) -> None:
    for parse in (hp.parse_hub_descriptor, hp.parse_port_status):
        with contextlib.suppress(hp.HubProtocolError):
            parse(data, usb3)  # type: ignore[operator]


def test_selector_forms() -> None:
    s = parse_selector("1-2.3")
    assert (s.bus, s.ports, s.vid) == (1, (2, 3), None) and str(s) == "1-2.3"
    assert parse_selector("2-1").ports == (1,)
    v = parse_selector("05e3:0608")
    assert (v.vid, v.pid, v.bus) == (0x05E3, 0x0608, None) and str(v) == "05e3:0608"
    assert parse_selector("05E3:0608") == v  # hex in either case
    for bad in ("1", "1-", "05e3", "x-1", "1-2..3"):
        with pytest.raises(ValueError, match="neither a hub location"):
            parse_selector(bad)


def test_open_reads_descriptor_and_switches_off_both() -> None:
    lights, backend = open_fake()
    assert isinstance(lights, Lights)
    assert setups(backend) == [GET_DESC_USB2, off(1), off(2)]
    assert backend.set_configuration_calls == 0
    assert lights.current() == Light.OFF
    hub = backend.hub("1-1")
    assert not hub.vbus(1) and not hub.vbus(2)


def test_white_uv_off_exact_transfers_and_state() -> None:
    lights, backend = open_fake()
    hub = backend.hub("1-1")
    n = len(backend.transfers)
    s1 = lights.set(Light.WHITE)
    assert setups(backend)[n:] == [on(1)]
    assert hub.power[:2] == [True, False]
    s2 = lights.set(Light.UV)
    assert setups(backend)[n + 1 :] == [off(1), on(2)]  # dark gap, never both lit
    assert hub.power[:2] == [False, True]
    s3 = lights.set(Light.OFF)
    assert setups(backend)[n + 3 :] == [off(2)]
    assert not any(hub.power[:2])
    assert s1.light == Light.WHITE and s2.light == Light.UV and s3.light == Light.OFF
    assert s1.t < s2.t < s3.t
    # stamped after the transfer that made the change: the last logged transfer time
    assert s2.t == lights.hub.log[-2].t and lights.hub.log[-2].on and lights.hub.log[-2].port == 2
    lights.set(Light.OFF)  # no change: no transfer
    assert len(backend.transfers) == n + 4


def test_read_back_port_status() -> None:
    lights, backend = open_fake()
    lights.set(Light.UV)
    n = len(backend.transfers)
    assert lights.port_power() == {"white": False, "uv": True}
    assert setups(backend)[n:] == [status(1), status(2)]


def test_verify_reads_back_after_each_switch() -> None:
    lights, backend = open_fake("fakehub://1-1?verify=1")
    n = len(backend.transfers)
    lights.set(Light.WHITE)
    assert setups(backend)[n:] == [on(1), status(1), status(2)]


def test_close_switches_everything_off_and_releases() -> None:
    lights, backend = open_fake()
    lights.set(Light.WHITE)
    n = len(backend.transfers)
    lights.close()
    assert setups(backend)[n:] == [off(1), off(2)]
    assert backend.closed  # handle disposed
    lights.close()  # idempotent
    assert len(backend.transfers) == n + 2


def test_usb3_hub_switches_both_halves() -> None:
    lights, backend = open_fake("fakehub://2-3")  # the USB3 half's location works too
    h2, h3 = backend.hub("1-3"), backend.hub("2-3")
    assert lights.hub.location == "1-3 + 2-3"
    assert [(t.location, t.setup) for t in backend.transfers[:2]] == [
        ("2-3", GET_DESC_USB3),
        ("1-3", GET_DESC_USB2),
    ]
    n = len(backend.transfers)
    lights.set(Light.WHITE)
    assert [(t.location, t.setup) for t in backend.transfers[n:]] == [
        ("1-3", on(1)),
        ("2-3", on(1)),
    ]
    assert h2.vbus(1) and h3.vbus(1)
    lights.set(Light.UV)
    assert not h2.vbus(1) and h2.vbus(2)
    assert lights.port_power() == {"white": False, "uv": True}  # 0x0200 on the USB3 half


def test_usb3_half_alone_would_leave_vbus_on() -> None:
    # Why both halves: switching only the USB3 half leaves VBUS up via the USB2 half.
    h2, h3 = [h for h in default_hubs() if h.location in ("1-3", "2-3")]
    h3.set_power(1, False)
    assert h2.vbus(1)
    h2.set_power(1, False)
    assert not h3.vbus(1)


def test_ganged_hub_is_refused_with_the_reason() -> None:
    backend = make_backend(default_hubs())
    with pytest.raises(DeviceError, match=r"ganged power switching.*& 3 = 0.*per-port") as e:
        open_lights(LightsConfig(url="usbhub://1-2"), backend=backend)
    assert "lights usbhub://1-2: hub 1-2 [1209:0002 USB2]" in str(e.value)
    assert [t.setup for t in backend.transfers] == [GET_DESC_USB2]  # nothing switched


def test_hub_without_switching_is_refused() -> None:
    with pytest.raises(DeviceError, match=r"no power switching \(hub descriptor"):
        open_fake("fakehub://1-4")


def test_select_by_vid_pid() -> None:
    lights, _ = open_fake("usbhub://1209:0001")
    assert lights.hub.location == "1-1"


def test_vid_pid_matching_several_hubs_is_refused() -> None:
    hubs = [FakeHub(1, (1,), id_product=0x0001), FakeHub(1, (2,), id_product=0x0001)]
    with pytest.raises(DeviceError, match=r"2 hubs match 1209:0001 .*select one by location"):
        open_lights(LightsConfig(url="usbhub://1209:0001"), backend=make_backend(hubs))


def test_missing_hub_lists_what_was_found() -> None:
    with pytest.raises(DeviceError, match=r"no USB hub at 3-1 \(hubs found: .*1-1 \[1209:0001"):
        open_fake("usbhub://3-1")


def test_ports_outside_the_hub_are_refused() -> None:
    with pytest.raises(DeviceError, match=r"uv_port 9 outside the hub's ports 1..4"):
        open_lights(
            LightsConfig(url="fakehub://1-1", white_port=1, uv_port=9),
        )


def test_permission_denied_says_what_to_do() -> None:
    backend = make_backend(default_hubs())
    backend.fail_open = errno.EACCES
    with pytest.raises(DeviceError, match=r"permission denied.*udev"):
        open_lights(LightsConfig(url="usbhub://1-1"), backend=backend)


def test_hub_unplugged_raises_naming_url() -> None:
    lights, backend = open_fake()
    backend.unplug("1-1")
    with pytest.raises(DeviceError, match=r"lights fakehub://1-1: hub 1-1: the hub is gone"):
        lights.set(Light.WHITE)


def test_lying_hub_passes_verify_but_vbus_stays_on() -> None:
    # The request being acknowledged proves nothing about the LED: the camera must check.
    hubs = default_hubs()
    hubs[2].lies = True
    backend = make_backend(hubs)
    lights = open_lights(LightsConfig(url="usbhub://1-1?verify=1"), backend=backend)
    lights.set(Light.OFF)
    assert lights.port_power() == {"white": False, "uv": False}
    assert backend.hub("1-1").vbus(1)


def test_url_errors() -> None:
    for url, msg in [
        ("sim", "rig.sim"),
        ("http://x", "expected usbhub://LOCATION"),
        ("usbhub://1-1?speed=3", "unknown option 'speed'"),
        ("usbhub://hub1", "neither a hub location"),
    ]:
        with pytest.raises(DeviceError, match=msg):
            open_lights(LightsConfig(url=url), backend=make_backend(default_hubs()))
