"""The optimised renderer draws exactly what its specification draws
(tests/sim/reference_render.py: the renderer before it was optimised), byte for byte,
for every catalog dish and with every effect; and so the whole session is the same."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from rig.config import load_catalog, load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.sim.geometry import DishPose
from rig.sweep import run_sweep
from tests.sim.identity import ReferenceRenderer, compare_sessions, record
from tests.simrig import EXAMPLE, small_config

DISHES = [d.name for d in load_catalog(EXAMPLE.parent / "dishes.toml").dishes]


def _render_both(tmp_path, dish: str, frames: int, width: int = 320, **sim: object) -> dict:
    """Sweep with the optimised renderer, rendering every frame a second time with the
    reference from the same inputs; returns counts of what was compared."""
    cfg = load_config(small_config(tmp_path, width=width, height=width * 9 // 16, **sim))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    w = rig.sim
    ref = ReferenceRenderer(
        w.cam,
        cfg.arena,
        cfg.sim,
        d,
        cfg.guide.height_at_zero_mm + cfg.guide.sweep_max_mm,
        w.seed,
    )
    fast = w.renderer.render
    seen = {"frames": 0, "mixed": 0, "glow": 0, "different": []}

    def render(proj, weights, t, seq, hidden=False, blur=(0.0, 0.0)):  # type: ignore[no-untyped-def]
        img, occl = fast(proj, weights, t, seq, hidden, blur)
        want, want_occl = ref.render(proj, weights, t, seq, hidden, blur)
        seen["frames"] += 1
        seen["mixed"] += sum(1 for v in weights.values() if np.any(v > 0)) > 1
        seen["glow"] += bool(occl is not None and occl.any() and not hidden)
        if not (img.dtype == want.dtype and np.array_equal(img, want)):
            seen["different"].append((seq, hashlib.sha1(img.tobytes()).hexdigest()[:8]))
        elif (occl is None) != (want_occl is None) or (
            occl is not None and not np.array_equal(occl, want_occl)
        ):
            seen["different"].append((seq, "occlusion"))
        return img, occl

    w.renderer.render = render  # type: ignore[method-assign]
    try:
        run_sweep(rig, cfg, d, robot, tmp_path / "s.mcap", frames=frames, sim=True)
    finally:
        rig.close()
    return seen


@pytest.mark.parametrize("dish", DISHES)
def test_every_frame_matches_the_specification(tmp_path, dish):
    seen = _render_both(tmp_path, dish, frames=150)
    assert seen["different"] == []
    assert seen["frames"] == 150
    assert seen["glow"] > 30  # the ink was drawn, not only the dish


def test_effects_and_mixed_frames_match_the_specification(tmp_path):
    # fog, glare, motion blur, hidden ink, and light jitter long enough to mix frames
    seen = _render_both(
        tmp_path,
        "soup-bowl",
        frames=150,
        fog=0.4,
        glare_spots=2,
        motion_blur=True,
        hide_ink_fraction=0.3,
        light_jitter_ms=6.0,
    )
    assert seen["different"] == []
    assert seen["mixed"] > 5


def test_large_frames_match_where_the_rows_are_split(tmp_path):
    # at 1280x720 the dish is big enough for the two-thread row split
    seen = _render_both(tmp_path, "dinner-plate", frames=12, width=1280)
    assert seen["different"] == []


def test_whole_session_is_identical_to_one_recorded_with_the_specification(tmp_path):
    config = small_config(tmp_path, width=256, height=144)
    a = record(config, "soup-bowl", 90, tmp_path / "a.mcap")
    b = record(config, "soup-bowl", 90, tmp_path / "b.mcap", reference=True)
    c = compare_sessions(a.path, b.path)
    assert c.differences == []
    assert c.images == 90 and c.messages > 6 * 90


def test_the_comparison_sees_a_changed_pixel(tmp_path):
    config = small_config(tmp_path, width=256, height=144)
    a = record(config, "sauce-dish", 20, tmp_path / "a.mcap")
    cfg = load_config(config)
    d = cfg.catalog.get("sauce-dish")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    render = rig.sim.renderer.render

    def off_by_one(*args, **kw):  # type: ignore[no-untyped-def]
        img, occl = render(*args, **kw)
        if args[3] == 7:
            img = img.copy()
            img[60:68, 60:68] = 255 - img[60:68, 60:68]  # one JPEG block, inverted
        return img, occl

    rig.sim.renderer.render = off_by_one
    try:
        run_sweep(rig, cfg, d, robot, tmp_path / "b.mcap", frames=20, sim=True)
    finally:
        rig.close()
    c = compare_sessions(a.path, tmp_path / "b.mcap")
    assert len(c.differences) == 1 and "/camera/image" in c.differences[0]


@pytest.mark.parametrize("dish", DISHES)
def test_projection_matches_the_specification(tmp_path, dish):
    cfg = load_config(small_config(tmp_path, width=640, height=360))
    d = cfg.catalog.get(dish)
    rig = open_sim_rig(cfg, d, choose_robot(d, cfg.robots), use_tilt=True)
    w = rig.sim
    ref = ReferenceRenderer(w.cam, cfg.arena, cfg.sim, d, 680.0, w.seed)
    rng = np.random.default_rng(5)
    try:
        for _ in range(40):
            pose = DishPose(
                *rng.uniform(-150, 150, 2),
                rng.uniform(0, 40),
                rng.uniform(0, 2 * np.pi),
                float(rng.choice([0.0, rng.uniform(0, 15)])),
                rng.uniform(0, 360),
            )
            cam_h = rng.uniform(380, 680)
            a, b = w.renderer.project(pose, cam_h), ref.project(pose, cam_h)
            for name in ("rot", "rings_px", "centres_px", "hull_px", "markers_px", "foot_px"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
            assert np.array_equal(a.marker_facing, b.marker_facing) and a.bbox == b.bbox
            assert all(
                np.array_equal(p, q) for p, q in zip(a.marker_polys, b.marker_polys, strict=True)
            )
    finally:
        rig.close()
