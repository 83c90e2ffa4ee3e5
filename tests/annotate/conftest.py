"""Simulated sessions for the annotation tests: recorded once per test run, small.

640x360 keeps a 3 mm marker at 1.5-3.5 px radius (the 320x180 test size makes it
sub-pixel, where the centroid targets stop meaning much), 300-360 frames each,
about two seconds of sweep per session on this machine.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

from rig.annotate.dedup import DedupConfig  # noqa: E402
from rig.annotate.pipeline import Options, annotate  # noqa: E402


def write_config(
    dest: Path,
    width: int = 640,
    height: int = 360,
    sim: dict[str, object] | None = None,
    guide: dict[str, object] | None = None,
) -> Path:
    """examples/sim.toml at another size, with [sim] and [guide] keys overridden."""
    text = (ROOT / "examples" / "sim.toml").read_text()
    text = re.sub(r"(?m)^width = \d+", f"width = {width}", text)
    text = re.sub(r"(?m)^height = \d+", f"height = {height}", text)
    for section, values in (("sim", sim or {}), ("guide", guide or {})):
        for key, value in values.items():
            v = str(value).lower() if isinstance(value, bool) else repr(value).replace("'", '"')
            text, n = re.subn(rf"(?m)^{key} = [^\n#]*", f"{key} = {v} ", text)
            if n == 0:
                text = text.replace(f"[{section}]\n", f"[{section}]\n{key} = {v}\n")
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "examples" / "dishes.toml", dest / "dishes.toml")
    path = dest / "rig.toml"
    path.write_text(text)
    return path


def record(config: Path, dish: str, frames: int, out: Path, seed: int | None = None) -> Path:
    from rig.cli import main

    args = [
        "sweep",
        "--sim",
        "--config",
        str(config),
        "--dish",
        dish,
        "--frames",
        str(frames),
        "--out",
        str(out),
        "--force",
    ]
    if seed is not None:
        args += ["--seed", str(seed)]
    r = CliRunner().invoke(main, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return out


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


def run(paths: list[Path], out: Path, **kw: object) -> dict:
    opts = Options(
        out=out, workers=kw.pop("workers", 0), executor=kw.pop("executor", "inline"), **kw
    )  # type: ignore[arg-type]
    return annotate(paths, opts)


@pytest.fixture(scope="session")
def nine_run(nine_session: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("ds_nine") / "ds"
    return run([nine_session], out, coco=True), out


@pytest.fixture(scope="session")
def grasp_run(grasp_session: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("ds_grasp") / "ds"
    return run([grasp_session], out, dedup=DedupConfig(px=8.0)), out
