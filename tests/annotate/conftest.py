"""Simulated sessions for the annotation tests: recorded once per test run, small.

640x360 keeps a 3 mm marker at 1.5-3.5 px radius (the 320x180 test size makes it
sub-pixel, where the centroid targets stop meaning much), 300-360 frames each,
about two seconds of sweep per session on this machine.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

from ann_sim import record, run, write_config  # noqa: E402

from rig.annotate.dedup import DedupConfig  # noqa: E402


@pytest.fixture(scope="session")
def nine_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Soup bowl with nine markers on the tilting Khepera, camera height sweeping,
    sensor noise and motion blur on, the ink covered in some 2 s blocks."""
    d = tmp_path_factory.mktemp("nine")
    cfg = write_config(
        d, sim={"noise_sigma": 2.0, "motion_blur": True, "hide_ink_fraction": 0.35, "seed": 4}
    )
    return record(cfg, "soup-bowl", 360, d / "nine.mcap")


@pytest.fixture(scope="session")
def grasp_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sauce dish (one marker) on the E-puck: no tilt, the camera held at one height,
    so the only reason to keep a pair is that the dish moved."""
    d = tmp_path_factory.mktemp("grasp")
    cfg = write_config(
        d, sim={"noise_sigma": 2.0, "seed": 2}, guide={"sweep_min_mm": 120, "sweep_max_mm": 120}
    )
    return record(cfg, "sauce-dish", 300, d / "grasp.mcap")


@pytest.fixture(scope="session")
def nine_run(nine_session: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("ds_nine") / "ds"
    return run([nine_session], out, coco=True), out


@pytest.fixture(scope="session")
def grasp_run(grasp_session: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("ds_grasp") / "ds"
    return run([grasp_session], out, dedup=DedupConfig(px=8.0)), out


@pytest.fixture(scope="session")
def sparse_session(nine_session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The nine-marker session with every other UV image gone (seq 3, 7, 11, ...):
    each remaining UV frame is 4 frames from the next, too far to interpolate, so
    its label must be carried by the white frames' outline track or by odometry."""
    from ann_sim import rewrite

    from rig.session import channels

    def sparse(topic: str, d: dict) -> dict | None:
        return None if topic == channels.IMAGE and d["seq"] % 4 == 3 else d

    return rewrite(nine_session, tmp_path_factory.mktemp("sparse") / "sparse.mcap", sparse)


@pytest.fixture(scope="session")
def blind_session(sparse_session: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sparse session without /robot/state: with square boxes (no outline
    track) nothing can carry its labels to the white frames' time."""
    from ann_sim import rewrite

    from rig.session import channels

    return rewrite(
        sparse_session,
        tmp_path_factory.mktemp("blind") / "blind.mcap",
        lambda t, d: None if t == channels.ROBOT else d,
    )
