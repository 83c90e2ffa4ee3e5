"""benchmarks/bench_fusion.py's line about the camera fixes, for a run that had none."""

from __future__ import annotations

import numpy as np

from benchmarks.bench_fusion import camera_line


def test_a_run_without_camera_fixes_says_so():
    lost = [{"found": False, "used": False}] * 3
    line = camera_line(lost, np.zeros(0))
    assert "tracked   0.0%" in line and "no camera fixes" in line and "3 results" in line
    assert "no /track/dish records" in camera_line([], np.zeros(0))


def test_a_run_with_fixes_gives_their_error():
    tracks = [{"found": True, "used": True}, {"found": False, "used": False}]
    line = camera_line(tracks, np.array([0.5, 1.5]))
    assert "tracked  50.0%" in line and "fix error max  1.50 mm" in line
