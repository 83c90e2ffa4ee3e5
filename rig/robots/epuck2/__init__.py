"""GCtronic e-puck2: sans-IO codec, threaded driver, and an emulator of the robot.

robot = open_robot(RobotConfig(name="e1", kind="epuck2", url="serial:///dev/rfcomm0"),
                   SystemClock())
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.clock import Clock
    from rig.config import RobotConfig
    from rig.robots.epuck2.driver import Epuck2


def open_robot(cfg: RobotConfig, clock: Clock) -> Epuck2:
    """Connect to the e-puck2 a config entry names (serial/rfcomm/pty: binary sercom;
    tcp://HOST[:PORT]: Wi-Fi, port 1000 by default). Raises DeviceError naming the
    robot and URL if it cannot be reached or does not answer."""
    from rig.robots.epuck2.driver import connect_epuck2
    from rig.robots.link import open_configured

    return open_configured(cfg, "epuck2", clock, connect_epuck2)
