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
        ("seed = 1", "seed = -1", "sim.seed", "expected an integer >= 0"),
        ("speed_mm_s = 128", "speed_mm_s = 300", "robots.epuck.speed_mm_s", "epuck2 top speed"),
        ("guard_mm = 10", "guard_mm = 150", "arena", "too small for robot"),
        ("width_mm = 500", "width_mm = 150", "arena", "guard_mm smaller"),
        ("hfov_deg = 90", "hfov_deg = 90\nfx = 600", "camera.fx", "either hfov_deg or"),
        ("hfov_deg = 90", "fy = 600", "camera.fx", "required with camera.fy"),
        ("exposure_ms = 5", "exposure_ms = 20", "camera.exposure_ms", "exceeds the frame"),
        ("has_tilt = true", 'has_tilt = "yes"', "robots.khepera.has_tilt", "true or false"),
        ("max_tilt_deg = 15", "max_tilt_deg = 30", "tilt.max_tilt_deg", "0..15"),
        ("every_n_frames = 1", "every_n_frames = 0", "lights.every_n_frames", "1..10000"),
        ("sweep_max_mm = 300", "sweep_max_mm = 301", "guide.sweep_max_mm", "0..300"),
        ('[rig]\nname = "sim-rig"', '[rig]\nname = "sim-rig"\nfoo = 1', "rig.foo", "unknown key"),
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
    with pytest.raises(ConfigError, match=r"bad.toml: is not valid TOML.*line 1"):
        load_config(p)


def test_camera_below_the_dish_is_a_config_error(tmp_path):
    from rig.robots.select import choose_robot
    from rig.sweep import check_geometry

    cfg = load_config(_edit(tmp_path, "height_at_zero_mm = 380", "height_at_zero_mm = 150"))
    soup = cfg.catalog.get("soup-bowl")
    khepera = choose_robot(soup, cfg.robots)
    with pytest.raises(ConfigError) as e:
        check_geometry(cfg, soup, khepera, tilt=True)
    assert "[guide.height_at_zero_mm]" in str(e.value) and str(cfg.path) in str(e.value)
    sauce = cfg.catalog.get("sauce-dish")
    check_geometry(cfg, sauce, choose_robot(sauce, cfg.robots), tilt=False)  # 73 mm: fits


def test_light_latency_that_spoils_every_pair_is_warned_about(tmp_path):
    from rig.sweep import timing_warnings

    assert timing_warnings(load_config(small_config(tmp_path))) == []
    # phase-locked switching aims at mid-gap whatever the latency
    assert timing_warnings(load_config(_edit(tmp_path, "latency_ms = 3", "latency_ms = 25"))) == []
    # requested on delivery, a 25 ms latency lands in the next exposure
    locked = _edit(tmp_path, 'control = "phase_locked"', 'control = "frame_locked"')
    locked.write_text(locked.read_text().replace("latency_ms = 3", "latency_ms = 25"))
    (w,) = timing_warnings(load_config(locked))
    assert "[lights.latency_ms]" in w and "no pairs" in w and "into the next exposure" in w
    # one period later it lands 1 ms after the readout: inside the guard, the other edge
    locked.write_text(locked.read_text().replace("latency_ms = 25", "latency_ms = 33.3"))
    (w,) = timing_warnings(load_config(locked))
    assert "within the 2 ms guard" in w
    # the jitter too large for the gap: what fits is named, for the configured rate
    (w,) = timing_warnings(load_config(_edit(tmp_path, "jitter_ms = 1 ", "jitter_ms = 3 ")))
    assert "[lights.jitter_ms]" in w and "every_n_frames = " in w and "fps <=" in w
    # and for what an opened camera reports (a real camera's fps read back)
    (w,) = timing_warnings(load_config(small_config(tmp_path)), fps=60.0)
    assert "no dark gap" in w


def test_exposure_and_readout_beyond_the_period_refused_for_every_camera(tmp_path):
    p = _edit(tmp_path, "fps = 30", "fps = 60")
    p.write_text(p.read_text().replace('url = "sim"', 'url = "opencv://0"', 1))
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "[camera.exposure_ms]" in str(e.value) and "no dark gap" in str(e.value)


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
