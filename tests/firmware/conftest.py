"""The firmware is not part of the rig package (it runs on the Pi from its own
bundle), so its tests import it from firmware/pi_zero directly."""

from __future__ import annotations

import sys
from pathlib import Path

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware" / "pi_zero"
if str(FIRMWARE_DIR) not in sys.path:
    sys.path.insert(0, str(FIRMWARE_DIR))
