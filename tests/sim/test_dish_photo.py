"""A catalog dish drawn from a top-down photo (`texture = "my-bowl.png"`)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from rig.cli import main
from rig.clock import SimClock
from rig.config import ConfigError, load_config
from rig.devices import Light
from rig.robots.kinematics import Pose
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sim.world import TwinWorld
from tests.simrig import sim_config

W, H = 640, 360


def _with_photo(tmp: Path, photo: np.ndarray | None, line: str = 'texture = "my-bowl.png"') -> Path:
    """examples/sim.toml with the soup bowl of the example catalog given `line`."""
    cfg = sim_config(tmp, W, H, {"sim": {"noise_sigma": 0.0}})
    if photo is not None:
        cv2.imwrite(str(tmp / "my-bowl.png"), photo)
    cat = tmp / "dishes.toml"
    cat.write_text(cat.read_text().replace('name = "soup-bowl"\n', f'name = "soup-bowl"\n{line}\n'))
    return cfg


def _halves() -> np.ndarray:
    """Left half blue, right half red (BGR), as a photo taken from above."""
    p = np.zeros((240, 240, 3), np.uint8)
    p[:, :120] = (200, 60, 30)
    p[:, 120:] = (30, 60, 200)
    return p


def _frame(cfg_path: Path, light: Light, yaw_deg: float = 0.0, tilt=(0.0, 0.0)):  # type: ignore[no-untyped-def]
    cfg = load_config(cfg_path)
    dish = cfg.catalog.get("soup-bowl")
    world = TwinWorld(cfg, dish, choose_robot(dish, cfg.robots), SimClock())
    world.pose = Pose(0.0, 0.0, 0.0)  # under the optical axis
    world.dish_yaw_offset = math.radians(yaw_deg)
    world.tilt_vec = np.array(tilt)
    proj = world.renderer.project(world.dish_pose(), world.camera_height_mm)
    img, _ = world.renderer.render(proj, {light: np.ones(H)}, 0.0, 0)
    world.renderer.close()
    return img, proj


def _side_colours(img: np.ndarray, proj) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Mean BGR of a patch halfway out to the rim on the image's left and right."""
    cx, cy = proj.centres_px[-1]
    r = (proj.hull_px[:, 0].max() - proj.hull_px[:, 0].min()) / 2
    left = img[int(cy) - 3 : int(cy) + 4, int(cx - 0.6 * r) - 3 : int(cx - 0.6 * r) + 4]
    right = img[int(cy) - 3 : int(cy) + 4, int(cx + 0.6 * r) - 3 : int(cx + 0.6 * r) + 4]
    return left.reshape(-1, 3).mean(0), right.reshape(-1, 3).mean(0)


def test_the_photo_is_relative_to_the_catalog_and_resolved(tmp_path):
    cfg = load_config(_with_photo(tmp_path, _halves()))
    assert cfg.catalog.get("soup-bowl").texture == str((tmp_path / "my-bowl.png").resolve())
    assert cfg.catalog.get("sauce-dish").texture == ""


@pytest.mark.parametrize(
    ("photo", "line", "message"),
    [
        (None, 'texture = "my-bowl.png"', r"\[dish\[3\]\.texture\] photo 'my-bowl.png' not found"),
        (None, "texture = 3", r"\[dish\[3\]\.texture\] expected a string"),
        (None, 'texture = ""', r"\[dish\[3\]\.texture\] expected the file name"),
        (
            np.zeros((8, 40, 3), np.uint8),
            'texture = "my-bowl.png"',
            r"is 40x8 px; expected at least",
        ),
    ],
)
def test_bad_photos_are_config_errors_naming_file_and_key(tmp_path, photo, line, message):
    cfg = _with_photo(tmp_path, photo, line)
    with pytest.raises(ConfigError, match=message) as e:
        load_config(cfg)
    assert "dishes.toml" in str(e.value)


def test_a_file_that_is_not_an_image_is_a_config_error(tmp_path):
    cfg = _with_photo(tmp_path, None)
    (tmp_path / "my-bowl.png").write_text("not a picture")
    with pytest.raises(ConfigError, match=r"\[dish\[3\]\.texture\] .*my-bowl.png is not an image"):
        load_config(cfg)


def test_sweep_cli_says_what_is_wrong_with_the_photo(tmp_path):
    cfg = _with_photo(tmp_path, None)
    out = tmp_path / "s.mcap"
    args = ["sweep", "--sim", "--config", str(cfg), "--dish", "soup-bowl", "--out", str(out)]
    r = CliRunner().invoke(main, [*args, "--frames", "3"])
    assert r.exit_code != 0
    assert "dish[3].texture" in r.output and "my-bowl.png" in r.output
    assert "Traceback" not in r.output and not out.exists()


def test_the_photo_is_laid_on_the_dish_and_turns_with_it(tmp_path):
    cfg = _with_photo(tmp_path, _halves())
    img, proj = _frame(cfg, Light.WHITE)
    left, right = _side_colours(img, proj)
    assert left[0] > left[2] + 40 and right[2] > right[0] + 40  # blue left, red right
    img, proj = _frame(cfg, Light.WHITE, yaw_deg=180.0)
    left, right = _side_colours(img, proj)
    assert left[2] > left[0] + 40 and right[0] > right[2] + 40  # turned half a turn


def test_the_photo_changes_nothing_outside_the_dish(tmp_path):
    plain, proj = _frame(
        sim_config(tmp_path / "plain", W, H, {"sim": {"noise_sigma": 0.0}}), Light.WHITE
    )
    photo, proj2 = _frame(_with_photo(tmp_path / "photo", _halves()), Light.WHITE)
    x0, y0, x1, y1 = proj.bbox
    assert proj2.bbox == proj.bbox
    outside = np.ones(plain.shape[:2], bool)
    outside[y0:y1, x0:x1] = False
    assert np.array_equal(plain[outside], photo[outside])
    assert not np.array_equal(plain[~outside], photo[~outside])


def test_a_photo_of_the_plain_colour_renders_as_the_plain_dish(tmp_path):
    rgb = (232, 220, 200)  # the soup bowl's colour_rgb
    uniform = np.empty((64, 64, 3), np.uint8)
    uniform[:] = rgb[::-1]
    plain, _ = _frame(
        sim_config(tmp_path / "plain", W, H, {"sim": {"noise_sigma": 0.0}}),
        Light.WHITE,
        tilt=(10.0, 4.0),
    )
    photo, _ = _frame(_with_photo(tmp_path / "photo", uniform), Light.WHITE, tilt=(10.0, 4.0))
    diff = np.abs(plain.astype(int) - photo.astype(int))
    assert diff.max() <= 1  # shading and tilt are the dish's, only the albedo is read


def test_the_ink_glows_under_uv_only(tmp_path):
    cfg = _with_photo(tmp_path, _halves())
    ink_bgr = np.array(load_config(cfg).catalog.get("soup-bowl").ink_rgb[::-1], float)
    for light, want in ((Light.UV, True), (Light.WHITE, False)):
        img, proj = _frame(cfg, light)
        u, v = proj.markers_px[-1]  # the grasp marker, at the centre of the top
        px = img[int(round(v)), int(round(u))].astype(float)
        assert bool(np.abs(px - ink_bgr).max() < 40) is want


def test_a_sweep_records_the_photo_dish(tmp_path):
    cfg = _with_photo(tmp_path, _halves())
    out = tmp_path / "s.mcap"
    args = ["sweep", "--sim", "--config", str(cfg), "--dish", "soup-bowl", "--out", str(out)]
    r = CliRunner().invoke(main, [*args, "--frames", "20"])
    assert r.exit_code == 0, r.output
    assert SessionReader(out).topics_present()[ch.IMAGE] == 20
    assert r.output.rstrip().splitlines()[-1].startswith("wall time: ")
