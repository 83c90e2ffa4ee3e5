"""examples/rig.toml: the real rig's config loads with the same validation as
examples/sim.toml, names a real URL for every device, and doctor accepts it."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from rig.cli import main
from rig.config import load_config
from rig.doctor import check_forms
from rig.guide.setup import plan

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_example_rig_config_loads_with_every_device_real() -> None:
    cfg = load_config(EXAMPLES / "rig.toml")
    urls = [r.url for r in cfg.robots] + [cfg.guide.url, cfg.lights.url, cfg.camera.url]
    assert cfg.tilt is not None
    urls.append(cfg.tilt.url)
    assert "sim" not in urls and len(urls) == 6
    cam = cfg.camera
    assert (cam.width, cam.height, cam.fps, cam.zed_left_eye) == (1280, 720, 30.0, True)
    assert cam.fx is not None and cam.fy is not None  # the "measure" placeholders
    # the raw text marks every placeholder intrinsic as one to measure
    for key in ("fx", "fy", "cx", "cy"):
        line = next(ln for ln in cfg.raw_toml.splitlines() if ln.startswith(f"{key} = "))
        assert "measure" in line
    assert {p.number: p.value for p in plan(cfg.guide, {})}[102] == 640.0
    assert all(c.ok for c in check_forms(cfg))


def test_both_examples_share_the_catalog_and_the_validation() -> None:
    sim, real = load_config(EXAMPLES / "sim.toml"), load_config(EXAMPLES / "rig.toml")
    assert sim.catalog == real.catalog
    assert (sim.guide.steps_per_mm, real.guide.steps_per_mm) == (640.0, 640.0)
    r = CliRunner().invoke(main, ["doctor", "--config", str(EXAMPLES / "rig.toml"), "--offline"])
    assert r.exit_code == 0, r.output
    assert r.output.count("URL form OK") == 6
