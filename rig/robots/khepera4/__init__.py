"""K-Team Khepera IV over kh4server: codec, threaded driver, and an emulator.

robot = open_robot(RobotConfig(name="k1", kind="khepera4",
                               url="ssh://root@khepera4?command=kh4server%20/dev/tty&pty=1"),
                   SystemClock())
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.clock import Clock
    from rig.config import RobotConfig
    from rig.robots.khepera4.driver import Khepera4


def open_robot(cfg: RobotConfig, clock: Clock) -> Khepera4:
    """Connect to the Khepera IV a config entry names (serial:// or ssh://). Raises
    DeviceError naming the robot and URL if it cannot be reached or does not answer."""
    from rig.robots.khepera4.driver import connect_khepera4
    from rig.robots.link import open_configured

    return open_configured(cfg, "khepera4", clock, connect_khepera4)
