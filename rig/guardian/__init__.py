"""The guardian: a small process that stops the rig when the process moving it dies.

Neither robot has a watchdog of its own, so a `rig sweep` killed with -9, by the
OOM killer, by a closed terminal or by a crash would leave a robot driving. The
guardian is started before any motion, gets everything it needs to reach each
device at start (`GuardSpec`), shares nothing else with its parent, and learns
of the parent's death from the operating system: the end of file on the pipe
whose only writer is the parent. Then it reopens each link through the
project's own drivers, stops the robots, switches the lights off, holds the
guide, and writes what it did next to the session (`rig recover` imports it).
The tilt firmware levels by itself once its controller falls silent (its own
watchdog), so the guardian leaves the tilt alone.
"""

from rig.guardian.client import Guardian, GuardianError, guarded
from rig.guardian.spec import GuardSpec, LightsSpec, RobotSpec, log_path_for

__all__ = [
    "GuardSpec",
    "Guardian",
    "GuardianError",
    "LightsSpec",
    "RobotSpec",
    "guarded",
    "log_path_for",
]
