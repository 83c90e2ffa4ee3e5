"""The sweep: the capture loop and what it needs (light control, motion
programs, the record step, the checks made before anything moves)."""

from rig.sweep.checks import CAMERA_CLEARANCE_MM, check_geometry, timing_warnings
from rig.sweep.loop import Capture, SweepFailed, SweepResult, run_sweep
from rig.sweep.motion import CoverageGrid, MotionProgram
from rig.sweep.steps import Progress, Snapshot

__all__ = [
    "CAMERA_CLEARANCE_MM",
    "Capture",
    "CoverageGrid",
    "MotionProgram",
    "Progress",
    "Snapshot",
    "SweepFailed",
    "SweepResult",
    "check_geometry",
    "run_sweep",
    "timing_warnings",
]
