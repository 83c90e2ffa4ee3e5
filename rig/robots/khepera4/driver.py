"""Khepera IV as a MobileRobot over kh4server, on serial/Bluetooth or over SSH.

URLs: `serial:///dev/rfcomm0?baud=115200` (kh4server bound to Bluetooth), or
`ssh://root@khepera4?command=kh4server%20/dev/tty&pty=1&known_hosts=...&key=...`
(kh4server run in the SSH session; it sets its tty to canonical, no echo), or any
other command whose stdin/stdout speak the protocol.

Units: speed in pulses per 10 ms, 1 unit = 0.678 mm/s (19,456 pulses a
revolution, 42 mm wheel); encoders are 32-bit pulse counts. The driver allows
±1200 units (≈ 813 mm/s) and refuses more with LimitError. Axle 105.4 mm
(libkhepera) by default; calibrate on the rig.
"""

from __future__ import annotations

from rig.clock import Clock
from rig.robots.khepera4 import codec
from rig.robots.khepera4.session import Kh4Session
from rig.robots.link import LinkedRobot, RobotLink, WheelUnits
from rig.transport import DEFAULT_TIMEOUT_S, open_transport

AXLE_MM = 105.4


def khepera4_units(wheel_diameter_mm: float = codec.WHEEL_DIAMETER_MM) -> WheelUnits:
    return WheelUnits(
        mm_per_count=codec.mm_per_pulse(wheel_diameter_mm),
        mm_s_per_unit=codec.mm_s_per_unit(wheel_diameter_mm),
        max_units=codec.MAX_SPEED_UNITS,
    )


class Khepera4(LinkedRobot):
    kind = "khepera4"

    def __init__(
        self,
        name: str,
        session: Kh4Session,
        clock: Clock,
        deadman_s: float = 0.5,
        axle_mm: float = AXLE_MM,
        wheel_diameter_mm: float = codec.WHEEL_DIAMETER_MM,
        period_s: float = 0.02,
        stall_timeout_s: float = 5.0,
    ) -> None:
        link = RobotLink(
            name,
            session,
            clock,
            deadman_s=deadman_s,
            period_s=period_s,
            counter_bits=32,
            stall_timeout_s=stall_timeout_s,
        )
        super().__init__(name, link, khepera4_units(wheel_diameter_mm), axle_mm)
        self.session = session
        link.start()


def connect_khepera4(
    name: str,
    url: str,
    clock: Clock,
    deadman_s: float = 0.5,
    axle_mm: float | None = None,
    wheel_diameter_mm: float = codec.WHEEL_DIAMETER_MM,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> Khepera4:
    transport = open_transport(url, timeout_s)
    return Khepera4(
        name,
        Kh4Session(transport),
        clock,
        deadman_s=deadman_s,
        axle_mm=axle_mm or AXLE_MM,
        wheel_diameter_mm=wheel_diameter_mm,
    )
