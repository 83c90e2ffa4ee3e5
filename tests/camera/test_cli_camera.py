"""`rig camera snapshot` on an image sequence."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from rig.cli import main


def test_snapshot_writes_the_frame_after_skipping(tmp_path: Path) -> None:
    (tmp_path / "seq").mkdir()
    for i in range(4):
        cv2.imwrite(str(tmp_path / "seq" / f"{i}.png"), np.full((48, 64, 3), 50 * i, np.uint8))
    out = tmp_path / "snap.png"
    args = ["camera", "snapshot", "--url", f"file://{tmp_path}/seq", "--out", str(out)]
    r = CliRunner().invoke(main, [*args, "--width", "64", "--height", "48", "--skip", "2"])
    assert r.exit_code == 0, r.output
    assert "frame 2 64x48" in r.output and "(fps)" in r.output
    img = cv2.imread(str(out))
    assert img is not None and int(img.mean()) == 100


def test_snapshot_errors_exit_non_zero(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        main, ["camera", "snapshot", "--url", "opencv:///dev/no-such-video", "--out", "x.png"]
    )
    assert r.exit_code == 1 and "camera opencv:///dev/no-such-video: cannot open" in r.output
    r = CliRunner().invoke(main, ["camera", "snapshot", "--out", "x.png"])
    assert r.exit_code == 2
