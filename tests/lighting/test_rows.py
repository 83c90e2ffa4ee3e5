"""The capture side's row check, on frames made here: two scenes (one under each
light) blended row by row with weights computed from the rolling-shutter model
in this file, not by the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from rig.devices import Light
from rig.lighting.rows import RowCheck, row_means

H, W = 240, 200
E, R = 0.005, 0.0184


def _scenes(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.3, 1.0, (H, W, 1))  # shading shared by both lights
    white = base * np.array([40.0, 150.0, 60.0])  # BGR: a green cloth
    white[60:140, 50:150] = base[60:140, 50:150] * 220.0  # a bright dish
    uv = base * np.array([120.0, 25.0, 75.0])  # everything violet
    uv[95:100, 95:100] = (60, 250, 90)  # the ink glows
    return white, uv


def _frame(t_change: float, before: np.ndarray, after: np.ndarray, noise: float = 2.0, seed=1):
    rows = np.arange(H)
    w = np.clip((rows * R / H + E - t_change) / E, 0, 1)[:, None, None]
    img = (1 - w) * before + w * after
    img += np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _checker(white: np.ndarray, uv: np.ndarray) -> RowCheck:
    rc = RowCheck()
    rc.reference(Light.WHITE, row_means(_frame(1.0, white, white, seed=9)))
    rc.reference(Light.UV, row_means(_frame(1.0, uv, uv, seed=8)))
    return rc


@pytest.mark.parametrize("direction", ["white->uv", "uv->white"])
def test_half_row_to_a_tenth_of_a_row_wherever_the_change_lands(direction):
    white, uv = _scenes()
    a, b = (white, uv) if direction == "white->uv" else (uv, white)
    rc = _checker(white, uv)
    errs = []
    for t in np.linspace(0.0015, R + E - 0.0015, 37):
        v = rc.check(row_means(_frame(float(t), a, b)))
        assert v.light == "mixed", t
        assert v.edge is not None and v.edge.precise
        assert (v.edge.before.value, v.edge.after.value) == tuple(direction.split("->"))
        errs.append(v.edge.row - (t - E / 2) * H / R)
        # the time it turns back into
        assert v.edge.time(0.0, E, R, H) == pytest.approx(t, abs=R / H * 0.25)
    assert np.max(np.abs(errs)) < 0.25 and abs(np.mean(errs)) < 0.1


def test_gain_does_not_move_the_half_row():
    white, uv = _scenes()
    rc, rc_dim = _checker(white, uv), _checker(0.6 * white, 0.6 * uv)
    for t in (0.004, 0.011, 0.019):
        r1 = rc.check(row_means(_frame(t, white, uv))).edge
        r2 = rc_dim.check(row_means(_frame(t, 0.6 * white, 0.6 * uv))).edge
        assert r1 is not None and r2 is not None
        assert r1.row == pytest.approx(r2.row, abs=0.3)


def test_pure_frames_stay_pure_under_noise_and_tiny_leaks_are_told_from_real_ones():
    white, uv = _scenes()
    rc = _checker(white, uv)
    for seed in range(10):
        assert rc.check(row_means(_frame(1.0, white, white, seed=seed))).light == "white"
        assert rc.check(row_means(_frame(1.0, uv, uv, seed=seed))).light == "uv"
    # 20 % of the top row's exposure under the old light: mixed, and which edge it is
    v = rc.check(row_means(_frame(0.001, white, uv)))
    assert v.light == "mixed" and v.edge is not None and v.edge.after == Light.UV
    # 1 % of the last row's exposure: below what the image can tell
    last_start = (H - 1) * R / H
    v = rc.check(row_means(_frame(last_start + 0.99 * E, white, uv)))
    assert v.light == "white"


def test_without_references_the_row_colours_still_see_both_lights():
    white, uv = _scenes()
    v = RowCheck().check(row_means(_frame(0.012, white, uv)))
    assert v.light == "mixed" and v.edge is not None and not v.edge.precise
    assert v.edge.before == Light.WHITE and v.edge.after == Light.UV
    assert RowCheck().check(row_means(_frame(1.0, uv, uv))).light == "uv"


def _plate(y_bottom: float, under_uv: bool) -> np.ndarray:
    """A bright disc (a white dinner plate, 0.6 of the width across) whose lowest
    point is at row `y_bottom`, drawn with numpy onto a zero image: under white
    it is near-white, under UV the cheap LEDs' violet cast makes it bright violet."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    r = 0.3 * W
    cy, cx = y_bottom - r, 0.45 * W
    inside = ((yy - cy) ** 2 + (xx - cx) ** 2) <= r * r
    colour = np.array([235.0, 90.0, 170.0]) if under_uv else np.array([235.0, 240.0, 238.0])
    return inside[:, :, None] * colour


def _with_plate(scene: np.ndarray, y_bottom: float, under_uv: bool) -> np.ndarray:
    plate = _plate(y_bottom, under_uv)
    return np.where(plate.any(axis=2, keepdims=True), plate, scene)


def test_a_bright_plate_moving_into_the_top_rows_of_uv_frames_leaves_them_pure():
    """The plate crosses the top rows frame by frame, under both lights alike (as
    it does on a moving dish, 8 rows a frame pair): no light changed, so every
    frame is pure. References follow the frames found pure, as the sweep's label
    step does, so one wrong verdict would stop them following."""
    white, uv = _scenes()
    rc = _checker(white, uv)
    for k, y in enumerate(np.arange(-10.0, 0.6 * H, 8.0)):
        # no change inside the frame (t = 1 s): one light, the plate 1.5 rows lower
        wf = _frame(1.0, _with_plate(white, float(y), False), white, seed=2 * k)
        uf = _frame(1.0, _with_plate(uv, float(y) + 1.5, True), uv, seed=2 * k + 1)
        vw, vu = rc.check(row_means(wf)), rc.check(row_means(uf))
        for v, f, light in ((vw, wf, Light.WHITE), (vu, uf, Light.UV)):
            if v.light == light.value:
                rc.reference(light, row_means(f))
        assert (vw.light, vu.light) == ("white", "uv"), (k, vw.reason, vu.reason)


@pytest.mark.parametrize("direction", ["white->uv", "uv->white"])
def test_a_real_switch_is_still_caught_with_the_plate_in_the_top_rows(direction):
    """The same scene with the plate half in: a light change inside the frame
    (near the top, where the plate is, and near the bottom) is mixed and its
    half row found as without the plate."""
    y = 0.3 * H
    white = _with_plate(_scenes()[0], y, False)
    uv = _with_plate(_scenes()[1], y, True)
    rc = _checker(white, uv)
    a, b = (white, uv) if direction == "white->uv" else (uv, white)
    for t in (0.0015, 0.004, 0.012, R + E - 0.0015):
        v = rc.check(row_means(_frame(t, a, b)))
        assert v.light == "mixed", t
        assert v.edge is not None and v.edge.precise
        assert v.edge.row == pytest.approx((t - E / 2) * H / R, abs=0.5)
    # 20 % of the top rows under the old light, only in a frame still lit mostly
    # by it, is caught with the plate covering those rows
    v = rc.check(row_means(_frame(0.001, a, b)))
    assert v.light == "mixed"
