"""E-puck2 as a MobileRobot: mm/s in, wrap-free odometry and sensors out.

The framing follows the URL: `serial://` (USB, Bluetooth `/dev/rfcommN`, ptys) and
`mem://` speak binary sercom; `tcp://HOST[:PORT]` (default port 1000) speaks the
Wi-Fi packets.

Units: speed in steps/s, 1000 steps per wheel revolution, so with a wheel of
`wheel_diameter_mm` (41 mm by default; published values range 40-41 mm, calibrate
on the rig against the camera) one step is π·41/1000 ≈ 0.129 mm and the ±1000
steps/s the driver allows is ≈ ±129 mm/s. Speeds beyond that raise LimitError
(see rig.robots.link.to_native for why refuse, not clamp). Step counters count
commanded steps, not measured ones: a stalled wheel is invisible here.
"""

from __future__ import annotations

import math

from rig.clock import Clock
from rig.robots.epuck2 import codec
from rig.robots.epuck2.sessions import SercomSession, WifiSession
from rig.robots.link import LinkedRobot, RobotLink, WheelUnits
from rig.transport import DEFAULT_TIMEOUT_S, Transport, open_transport, scheme_of
from rig.transport.tcp import open_tcp

WIFI_PORT = 1000
WHEEL_DIAMETER_MM = 41.0
AXLE_MM = 53.0  # GCtronic's figure; Cyberbotics calibrated 56.85 mm: calibrate on the rig


def epuck2_units(wheel_diameter_mm: float = WHEEL_DIAMETER_MM) -> WheelUnits:
    mm_per_step = math.pi * wheel_diameter_mm / codec.STEPS_PER_REV
    return WheelUnits(
        mm_per_count=mm_per_step,
        mm_s_per_unit=mm_per_step,
        max_units=codec.SPEED_LIMIT_STEPS_S,
    )


class Epuck2(LinkedRobot):
    kind = "epuck2"

    def __init__(
        self,
        name: str,
        session: SercomSession | WifiSession,
        clock: Clock,
        deadman_s: float = 0.5,
        axle_mm: float = AXLE_MM,
        wheel_diameter_mm: float = WHEEL_DIAMETER_MM,
        period_s: float = 0.02,
        stall_timeout_s: float = 5.0,
    ) -> None:
        link = RobotLink(
            name,
            session,
            clock,
            deadman_s=deadman_s,
            period_s=period_s,
            counter_bits=16,  # the binary step counters are int16 and wrap
            stall_timeout_s=stall_timeout_s,
        )
        super().__init__(name, link, epuck2_units(wheel_diameter_mm), axle_mm)
        self.session = session
        link.start()

    def calibrate_ir(self) -> None:
        """Ask for one IR calibration (nothing in front of the sensors!)."""
        self.session.request_calibration()


def open_epuck2_transport(url: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> Transport:
    if scheme_of(url) == "tcp":
        return open_tcp(url, timeout_s, default_port=WIFI_PORT)
    return open_transport(url, timeout_s)


def session_for(url: str, transport: Transport) -> SercomSession | WifiSession:
    if scheme_of(url) == "tcp":
        return WifiSession(transport)
    return SercomSession(transport)


def connect_epuck2(
    name: str,
    url: str,
    clock: Clock,
    deadman_s: float = 0.5,
    axle_mm: float | None = None,
    wheel_diameter_mm: float = WHEEL_DIAMETER_MM,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> Epuck2:
    transport = open_epuck2_transport(url, timeout_s)
    return Epuck2(
        name,
        session_for(url, transport),
        clock,
        deadman_s=deadman_s,
        axle_mm=axle_mm or AXLE_MM,
        wheel_diameter_mm=wheel_diameter_mm,
    )
