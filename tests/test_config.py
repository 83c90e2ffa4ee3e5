from pathlib import Path

import pytest

from rig.config import ConfigError, load_catalog, load_config
from tests.simrig import ROOT, small_config


def test_example_config_loads():
    cfg = load_config(ROOT / "examples" / "sim.toml")
    assert cfg.camera.width == 1280 and cfg.camera.height == 720
    assert {r.kind for r in cfg.robots} == {"epuck2", "khepera4"}
    assert len(cfg.catalog.dishes) >= 3
    assert len({d.diameter_mm for d in cfg.catalog.dishes}) >= 3
    intr = cfg.camera.intrinsics()
    assert intr.fx == pytest.approx(640.0)  # 90° horizontal field of view over 1280 px


def _edit(tmp_path: Path, old: str, new: str) -> Path:
    p = small_config(tmp_path)
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize(
    ("old", "new", "key", "expect"),
    [
        ("width = 320", 'width = "wide"', "camera.width", "expected an integer"),
        ("fps = 30", "fps = -1", "camera.fps", "expected 0.1..1000"),
        ("travel_mm = 300", "travel_mm = 300\ntravle = 1", "guide.travle", "unknown key"),
        (
            'kind = "epuck2"',
            'kind = "roomba"',
            "robots.epuck.kind",
            "expected one of epuck2, khepera4",
        ),
        ('background = "green"', 'background = "pink"', "sim.background", "green, black, rack"),
        ("uv_port = 2", "uv_port = 1", "lights.uv_port", "must differ"),
        ('catalog = "dishes.toml"', 'catalog = "nope.toml"', "rig.catalog", "not found"),
    ],
)
def test_config_errors_name_file_key_and_expectation(tmp_path, old, new, key, expect):
    p = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value)
    assert f"[{key}]" in str(e.value)
    assert expect in str(e.value)


def test_invalid_toml_names_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[camera\nwidth=1")
    with pytest.raises(ConfigError, match=r"bad.toml.*not valid TOML"):
        load_config(p)


def test_catalog_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(
        '[[dish]]\nname="a"\nclass_id=0\ndiameter_mm=100\nheight_mm=20\nweight_g=50\n'
        "ink_rgb=[0,255,0]\nbox_mm=100\n"
        '[[dish]]\nname="b"\nclass_id=0\ndiameter_mm=100\nheight_mm=20\nweight_g=50\n'
        "ink_rgb=[0,255,0]\nbox_mm=100\n"
    )
    with pytest.raises(ConfigError, match=r"\[dish\[1\]\.class_id\] class id 0 is already 'a'"):
        load_catalog(p)
    p.write_text(
        '[[dish]]\nname="a"\nclass_id=0\ndiameter_mm=100\nheight_mm=20\nweight_g=50\n'
        "ink_rgb=[0,300,0]\nbox_mm=100\n"
    )
    with pytest.raises(ConfigError, match=r"\[dish\[0\]\.ink_rgb\] expected \[r, g, b\]"):
        load_catalog(p)


def test_unknown_dish_lists_the_catalog():
    cfg = load_config(ROOT / "examples" / "sim.toml")
    with pytest.raises(ConfigError, match=r"no dish named 'teapot'.*sauce-dish"):
        cfg.catalog.get("teapot")
