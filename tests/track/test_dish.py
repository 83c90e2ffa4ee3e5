"""The dish tracker: on drawn scenes made here (not by rig.sim), properties that
must hold whatever the scene (locality, gain invariance, sub-pixel accuracy), and
generous accuracy on a few rendered frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from rig.config import load_config
from rig.devices import Light
from rig.rig import open_sim_rig
from rig.robots.kinematics import Pose
from rig.robots.select import choose_robot, dish_base_z_mm
from rig.track.dish import DishTracker
from tests.simrig import small_config

W, H = 640, 360


def _scene(
    cx: float, cy: float, r: float, bg: str = "cloth", seed: int = 0, dish=(225, 225, 220)
) -> np.ndarray:
    """A disc, shaded darker on one side, on a textured cloth or a bar grid."""
    rng = np.random.default_rng(seed)
    img = np.empty((H, W, 3), np.float32)
    if bg == "cloth":
        img[:] = (60, 150, 40)
        img += cv2.GaussianBlur(rng.normal(0, 8, (H, W, 1)).astype(np.float32), (0, 0), 2)[
            ..., None
        ]
    else:  # bars, brighter than the disc's shadowed side
        img[:] = (30, 30, 32)
        for x in range(7, W, 23):
            img[:, x : x + 5] = (150, 135, 120)
        for y in range(11, H, 23):
            img[y : y + 5, :] = (140, 125, 110)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    d = np.hypot(xx - cx, yy - cy)
    alpha = np.clip(r + 0.5 - d, 0, 1)[..., None]  # anti-aliased edge at radius r
    shade = 0.45 + 0.55 * np.clip(0.5 - 0.5 * (xx - cx + yy - cy) / (1.5 * r), 0, 1)
    disc = shade[..., None] * np.array(dish, np.float32)
    out = img * (1 - alpha) + disc * alpha
    out += rng.normal(0, 2.0, out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("bg", ["cloth", "bars"])
def test_sub_pixel_centre_and_radius_on_drawn_discs(bg):
    rng = np.random.default_rng(1)
    tr = DishTracker()
    for i in range(8):
        r = rng.uniform(35, 90)
        cx, cy = rng.uniform(r + 5, W - r - 5), rng.uniform(r + 5, H - r - 5)
        img = _scene(cx, cy, r, bg, seed=i)
        prior = (cx + rng.uniform(-8, 8), cy + rng.uniform(-8, 8))
        # the rig knows the rim's radius to a few per cent (catalog diameter, guide
        # height); the tracker rejects rings outside that (a cup's inner rim)
        fix = tr.track(img, prior, r * rng.uniform(0.97, 1.03))
        assert fix.found, (i, fix)
        # on bars, a bar edge tangent to the disc's dark side can pull the outline by ~2 px
        bound = 0.8 if bg == "cloth" else 2.5
        assert math.dist(fix.centre_px, (cx, cy)) < bound, (i, fix.centre_px, (cx, cy))
        assert abs(fix.radius_px - r) < 1.5
        assert 0.5 < fix.confidence <= 1.0


def test_locality_clutter_and_light_far_from_the_dish_change_nothing():
    img = _scene(200, 180, 60)
    tr = DishTracker()
    base = tr.track(img, (205, 176), 60)
    other = img.copy()
    # far away: a bright rail, a glare blob, the cloth twice as bright
    other[:, 420:] = np.clip(other[:, 420:].astype(np.int32) * 2, 0, 255).astype(np.uint8)
    other[10:30, 330:640] = 240
    cv2.circle(other, (560, 300), 50, (255, 255, 255), -1)
    moved = tr.track(other, (205, 176), 60)
    assert moved.centre_px == base.centre_px and moved.confidence == base.confidence


def test_gain_invariance():
    img = _scene(300, 170, 70, "bars")
    tr = DishTracker()
    base = tr.track(img, (296, 175), 70)
    for gain in (0.6, 1.3):
        dim = np.clip(img.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        fix = tr.track(dim, (296, 175), 70)
        assert fix.found and math.dist(fix.centre_px, base.centre_px) < 0.3, gain


def test_no_dish_is_not_found_and_acquisition_finds_one_without_a_prior():
    rng = np.random.default_rng(3)
    empty = _scene(-500, -500, 10)
    tr = DishTracker()
    assert not tr.track(empty, (320, 180), 60).found
    assert not tr.follow(empty, 60).found
    img = _scene(470, 120, 55, seed=4)
    r = 55 * rng.uniform(0.95, 1.05)
    fix = DishTracker().acquire(img, r)  # the whole search at once
    assert fix.found and math.dist(fix.centre_px, (470, 120)) < 1.0
    # by `follow`, on its budget: the vote and its probes, then the best verified
    tr = DishTracker()
    first = tr.follow(img, r)
    assert first.found and math.dist(first.centre_px, (470, 120)) < 1.0


def test_dish_partly_out_of_the_frame_uses_the_rays_inside():
    img = _scene(40, 180, 70, seed=5)  # 30 px of it beyond the left edge
    fix = DishTracker().track(img, (45, 178), 70)
    # the box is of the visible part's outline fit: its centre keeps the true y
    assert fix.found and abs(fix.centre_px[1] - 180) < 1.5


@pytest.mark.parametrize(
    "dish,bg", [("sauce-dish", "rack"), ("soup-bowl", "green"), ("dinner-plate", "black")]
)
def test_rendered_frames_centre_within_2px_of_the_truth_box(tmp_path, dish, bg):
    cfg = load_config(small_config(tmp_path, width=640, height=360, background=bg, seed=4))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    w, cam = rig.sim, rig.camera
    assert w is not None
    rng = np.random.default_rng(2)
    tr = DishTracker()
    errs = []
    for _ in range(6):
        a = w.area
        w.pose = Pose(rng.uniform(a.x0, a.x1), rng.uniform(a.y0, a.y1), rng.uniform(0, 6.3))
        w.guide_z = w.guide_target = rng.uniform(0, 300)
        if w.has_tilt:
            t, p = rng.uniform(0, 15), rng.uniform(0, 6.3)
            w.tilt_vec = w.tilt_target = np.array([t * math.cos(p), -t * math.sin(p)])
        w.set_light(Light.WHITE, w.clock.now() - 0.5)
        f = cam.read()
        box = cam.truth_message(f.seq)["box_px"]
        c = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        rim = dish_base_z_mm(d, robot.kind, w.has_tilt)
        r_exp = d.diameter_mm / 2 * cam.intrinsics.fx / (w.camera_height_mm - rim)
        fix = tr.track(f.image, (c[0] + rng.uniform(-6, 6), c[1] + rng.uniform(-6, 6)), r_exp)
        errs.append(math.dist(fix.centre_px, c) if fix.found else math.inf)
    assert sorted(errs)[-2] < 2.0, errs  # generous: one frame of six may miss
    rig.close()


# --- properties that must hold whatever the scene -------------------------------------------


def _moving(bg: str, path: list[tuple[float, float]], r: float, seed: int = 0) -> list[np.ndarray]:
    return [_scene(x, y, r, bg, seed=seed + i) for i, (x, y) in enumerate(path)]


@pytest.mark.parametrize("bg", ["cloth", "bars"])
def test_translation_equivariance(bg):
    """Moving the whole scene by (dx, dy) moves the estimate by (dx, dy)."""
    img = _scene(300, 170, 62, bg, seed=1)
    base = DishTracker().track(img, (304, 166), 62)
    for dx, dy in ((17, 0), (0, -23), (-31, 12)):
        shifted = np.roll(img, (dy, dx), axis=(0, 1))
        fix = DishTracker().track(shifted, (304 + dx, 166 + dy), 62)
        assert fix.found
        moved = (fix.centre_px[0] - base.centre_px[0], fix.centre_px[1] - base.centre_px[1])
        assert math.dist(moved, (dx, dy)) < 0.3, (dx, dy, moved)


def test_out_of_view_is_low_confidence_not_a_guess():
    """Dish gone (left the frame, or covered): no fix, low confidence, and the
    tracker finds the dish again when it comes back."""
    tr = DishTracker()
    path = [(200 + 6 * i, 180) for i in range(6)]
    for i, img in enumerate(_moving("cloth", path, 55)):
        assert tr.follow(img, 55, None, 600.0).found or i == 0  # the first: searching
    empty = _scene(-500, -500, 10, seed=9)
    for _ in range(4):
        fix = tr.follow(empty, 55, None, 600.0)
        assert not fix.found and fix.confidence < tr.cfg.min_confidence
    back = _scene(420, 150, 55, seed=11)
    fix = DishTracker().follow(back, 55, None, 600.0)
    for _ in range(3):
        fix = tr.follow(back, 55, None, 600.0)
        if fix.found:
            break
    assert fix.found and math.dist(fix.centre_px, (420, 150)) < 1.0


def test_floor_model_ignores_changes_beyond_the_window():
    """With the floor learned, the fix depends on the pixels near the dish only."""
    path = [(150 + 8 * i, 180 + 2 * i) for i in range(8)]
    frames = _moving("bars", path, 60)
    a, b = DishTracker(), DishTracker()
    for img in frames:
        fa = a.follow(img, 60, None, 600.0)
        other = img.copy()
        other[:, 470:] = 255 - other[:, 470:]  # far from the dish: inverted
        fb = b.follow(other, 60, None, 600.0)
        assert fa.centre_px == fb.centre_px and fa.confidence == fb.confidence


def test_bar_edges_near_the_dark_rim_weigh_less_once_the_floor_is_learned():
    """Bars brighter than the dish's shaded side pull a colour-edge outline toward
    them; with the floor learned from where the dish was before (camera height
    given), the bar edges are the floor's and the outline stays on the dish. At a
    coarse work scale (32 px of radius), where the bars' pull shows: at the default
    finer scale the colour edges alone already hold this disc within 0.2 px rms."""
    from rig.track.dish import TrackerConfig

    def errors(camera_height_mm: float | None) -> np.ndarray:
        tr = DishTracker(TrackerConfig(work_radius=32.0))
        errs = []
        for i in range(30):
            cx, cy = 150 + 7.3 * i, 120 + 3.1 * i
            fix = tr.follow(_scene(cx, cy, 60, "bars", seed=i), 60, None, camera_height_mm)
            errs.append(math.dist(fix.centre_px, (cx, cy)) if fix.found else math.inf)
        return np.array(errs[10:])  # after the first frames have shown the floor

    colour_only, with_floor = errors(None), errors(600.0)
    rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
    assert rms(with_floor) < 0.75 * rms(colour_only), (with_floor, colour_only)
    assert with_floor.max() < 1.4, with_floor


def test_floor_model_is_valid_at_other_camera_heights():
    """The floor seen from 600 mm, compared with the same floor seen from 500 mm
    (scaled about the principal point by 600/500): the distance is the noise's."""
    from rig.track.floor import FloorModel, View, Window

    rng = np.random.default_rng(8)
    world = cv2.GaussianBlur(rng.uniform(0, 255, (900, 1600, 3)).astype(np.float32), (0, 0), 6)
    world = np.clip((world - 127) * 6 + 127, 0, 255)  # texture with edges

    def view_at(hgt: float) -> np.ndarray:
        k = 600.0 / hgt  # magnification relative to 600 mm
        pp = ((W - 1) / 2, (H - 1) / 2)
        m = np.array([[k, 0, pp[0] - k * 800], [0, k, pp[1] - k * 450]])
        return cv2.warpAffine(world, m, (W, H), flags=cv2.INTER_LINEAR).astype(np.uint8)

    pp = ((W - 1) / 2, (H - 1) / 2)
    model = FloorModel((H, W), 2, View(600.0, pp))
    win = Window(0, 0, 2, W // 2, H // 2)
    at600 = cv2.resize(view_at(600.0), (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    model.update(View(600.0, pp), win, at600, (-1000.0, -1000.0), 1.0)
    at500 = cv2.resize(view_at(500.0), (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    ys, xs = np.mgrid[40:140, 60:260].astype(np.float32)
    colours = at500[ys.astype(int), xs.astype(int)].astype(np.float32)
    d, known = model.distance(View(500.0, pp), win, xs, ys, colours)
    assert known.mean() > 0.99
    assert np.median(d) < 3.0, np.median(d)
    # and a wrong height is seen as not floor: the test can fail
    d_wrong, _ = model.distance(View(560.0, pp), win, xs, ys, colours)
    assert np.median(d_wrong) > 3 * max(1.0, float(np.median(d)))


@pytest.mark.parametrize("dish,bg", [("brass", "rack"), ("wood", "felt"), ("gravel", "black")])
def test_photo_dishes_centre_within_a_pixel_of_the_truth_box(dish, bg):
    """Material made without rig.sim: real photographs (tests/photorig), tilted, moving."""
    from tests.photorig import PhotoRig, Scene

    scene = Scene(width=640, height=360, dish=dish, background=bg, tilt_deg=10.0, seed=3)
    rig = PhotoRig(scene)
    tr = DishTracker()
    errs = []
    for seq in range(0, 40, 2):  # the white frames
        f = rig.frame(seq)
        fix = tr.follow(f.image, scene.dish_radius_px, None, scene.camera_height_mm)
        b = f.truth["box_px"]
        c = ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
        errs.append(math.dist(fix.centre_px, c) if fix.found else math.inf)
    assert np.mean(np.array(errs) < 1.0) >= 0.9, errs


def _with_print(img: np.ndarray, x: float, y: float, r: float) -> np.ndarray:
    """A static look-alike pasted in: the very disc `_scene` draws, at (x, y)."""
    look = _scene(x, y, r, seed=99)
    yy, xx = np.mgrid[0:H, 0:W]
    m = np.hypot(xx - x, yy - y) <= r + 3
    out = img.copy()
    out[m] = look[m]
    return out


def test_a_static_look_alike_is_not_chosen_once_the_dish_has_moved():
    """A print identical to the dish lies still on the table; the dish moves. With no
    pose prediction, whichever the first frame locks onto, the tracker is on the
    moving dish once it has moved, and stays there."""
    tr = DishTracker()
    errs = []
    for i in range(24):
        cx, cy = 420 - 4.0 * i, 200 + 1.5 * i
        img = _with_print(_scene(cx, cy, 55, seed=i), 140, 150, 55)
        fix = tr.follow(img, 55, None, 600.0)
        errs.append(math.dist(fix.centre_px, (cx, cy)) if fix.found else math.inf)
    assert max(errs[-8:]) < 1.0, errs
    # and the property is the motion's, not the place's: the print where the dish
    # starts and the dish moving away from it is the same test
    tr = DishTracker()
    for i in range(24):
        cx, cy = 160 + 4.0 * i, 150 + 1.5 * i
        img = _with_print(_scene(cx, cy, 55, seed=i), 160, 150, 55) if i > 14 else None
        img = _scene(cx, cy, 55, seed=i) if img is None else img
        fix = tr.follow(img, 55, None, 600.0)
    assert fix.found and math.dist(fix.centre_px, (cx, cy)) < 1.0


def test_a_ring_smaller_than_the_dish_can_look_is_not_the_outline():
    """A bright inner ring (a cup's rim inside the dish) stronger than the dish's own
    faint edge: the outline found is the dish's, the one the expected radius allows."""
    img = _scene(300, 180, 70, "cloth", seed=2, dish=(70, 140, 60))  # faint against cloth
    cv2.circle(img, (300, 180), 60, (250, 250, 250), 4)
    fix = DishTracker().track(img, (303, 177), 70)
    assert fix.found and abs(fix.radius_px - 70) < 2.0, fix
    assert math.dist(fix.centre_px, (300, 180)) < 1.0


def test_work_per_frame_is_bounded_whatever_happens(monkeypatch):
    """Tracking, losing the dish, a look-alike, searching the whole frame and finding
    the dish again: no white frame does more than the budget's passes and votes (a
    search that does not fit is carried on at the next frame, reporting not found
    with confidence 0), and the dish is found again within a few frames."""
    import rig.track.dish as dish_mod

    tr = DishTracker()
    work = {"passes": 0, "votes": 0, "probes": 0}
    real_pass, real_vote = tr._pass, dish_mod.hough_candidates
    assert tr._prober is not None
    real_probe = tr._prober._pass

    def counted(key, fn):
        def run(*a, **k):
            work[key] += 1
            return fn(*a, **k)

        return run

    monkeypatch.setattr(tr, "_pass", counted("passes", real_pass))
    monkeypatch.setattr(tr._prober, "_pass", counted("probes", real_probe))
    monkeypatch.setattr(dish_mod, "hough_candidates", counted("votes", real_vote))
    frames = [_scene(200 + 5 * i, 180, 55, seed=i) for i in range(6)]
    frames += [_scene(-500, -500, 10, seed=20 + i) for i in range(4)]  # gone
    frames += [_with_print(_scene(430 - 3 * i, 150, 55, seed=40 + i), 140, 250, 55)
               for i in range(16)]  # fmt: skip
    found = []
    for img in frames:
        work.update(passes=0, votes=0, probes=0)
        fix = tr.follow(img, 55, None, 600.0)
        # a vote and its probes (at a third of the resolution) count one unit
        assert work["passes"] + work["votes"] == tr.spent <= tr.cfg.pass_budget
        assert work["probes"] <= tr.cfg.search_candidates * work["votes"]
        if not fix.found:
            assert fix.confidence == 0.0
        found.append(fix.found)
    assert all(found[:6]) and not any(found[6:10])  # the first frame votes and verifies
    assert all(found[13:]), found  # searching again takes at most three frames
    assert math.dist(fix.centre_px, (430 - 3 * 15, 150)) < 1.0


def test_the_dish_taking_over_from_a_look_alike_is_followed_from_the_next_frame():
    """Locked onto a static print (the dish was not in view yet), the tracker hands over
    to the moving dish once the print has held still; from then on every frame is a
    fix on the dish. The hand-over is a jump, not motion: a velocity from the print to
    the dish would send the next frame's search as far beyond the dish as the print
    is from it, and spend the frame's budget there."""
    tr = DishTracker()
    on_dish = []
    for i in range(30):
        cx, cy = (470 - 3.0 * i, 220 + 1.0 * i) if i >= 3 else (-500, -500)
        img = _with_print(_scene(cx, cy, 55, seed=i), 140, 130, 55)
        fix = tr.follow(img, 55, None, 600.0)
        if i < 3:  # the first frame searches; the print is found at the next
            assert i == 0 or (fix.found and math.dist(fix.centre_px, (140, 130)) < 1.0)
            continue
        on_dish.append(fix.found and math.dist(fix.centre_px, (cx, cy)) < 1.0)
    first = on_dish.index(True)  # the hand-over
    assert first < 16, on_dish
    assert all(on_dish[first:]), on_dish


def test_the_periodic_whole_band_search_keeps_the_surer_or_the_outer_ring():
    """Every `reband_every` guided fixes the whole band is searched too. Its ring
    replaces the guided one when surer, or when outside it and nearly as sure (the
    outline is the dish's outermost edge; the guide may have been given an inner
    rim); an inner ring that is less sure (a noisy rack's inner edge) does not."""
    from rig.track.dish import DishFix

    def fix(r, conf):
        return DishFix(True, (300.0, 180.0), r, (300 - r, 180 - r, 300 + r, 180 + r), conf, 40)

    img = _scene(300, 180, 55)
    for guided, band, kept in [
        (fix(55, 0.88), fix(52, 0.80), "guided"),  # inner, less sure
        (fix(55, 0.80), fix(52, 0.85), "band"),  # surer
        (fix(55, 0.88), fix(57, 0.81), "band"),  # outer, nearly as sure
        (fix(55, 0.88), fix(57, 0.70), "guided"),  # outer, far less sure
        (fix(55, 0.88), fix(55.2, 0.85), "guided"),  # the same edge, less sure
    ]:
        tr = DishTracker()
        tr._track = lambda *a, b=band, **k: b  # type: ignore[method-assign]
        got = tr._reband(img, 55, guided, _budget(tr))
        assert got is (guided if kept == "guided" else band), (guided, band, kept)


def _budget(tr):
    from rig.track.dish import _Budget

    return _Budget(tr.cfg.pass_budget)


def test_a_re_band_correction_moves_the_position_not_the_velocity():
    """When the periodic whole-band search takes another ring than the guided one, the
    step between the two fixes is a correction, not the dish's motion: the next
    frame's prior is the corrected fix moved on by the velocity the guided fixes had,
    neither the corrected fix alone (a frame's motion behind: the whole-band pass
    from there loses a fast dish) nor an extrapolation through the correction (as far
    beyond the dish as the correction was)."""
    from dataclasses import replace

    tr = DishTracker()
    real = tr._reband
    corrected = []

    def reband(image, r_exp, fix, budget):
        real(image, r_exp, fix, budget)
        assert tr.last is not None and tr._before is not None
        v = (
            tr.last.centre_px[0] - tr._before.centre_px[0],
            tr.last.centre_px[1] - tr._before.centre_px[1],
        )
        moved = (fix.centre_px[0] + 5.0, fix.centre_px[1])  # an outer ring, off by 5 px
        corrected.append((moved, v))
        return replace(fix, centre_px=moved, radius_px=1.05 * fix.radius_px)

    seen = []
    spy = tr._track_priors

    def track_priors(image, priors, *a):
        seen.append(list(priors))
        return spy(image, priors, *a)

    tr._reband = reband  # type: ignore[method-assign]
    tr._track_priors = track_priors  # type: ignore[method-assign]
    for i in range(16):
        tr.follow(_scene(200 + 4 * i, 180, 55, seed=i), 55, None, 600.0)
        if corrected:
            break
    assert corrected, "no re-band within 16 frames"
    (mx, my), (vx, vy) = corrected[0]
    assert 3.0 < vx < 5.0 and abs(vy) < 1.0  # the guided fixes follow the dish: 4 px a frame
    tr.follow(_scene(200 + 4 * (i + 1), 180, 55, seed=i + 1), 55, None, 600.0)
    assert seen[-1][0] == pytest.approx((mx + vx, my + vy)), seen[-1]
    assert (mx, my) in seen[-1][1:]  # then the corrected fix itself


def _photo_session(dish: str, bg: str, frames: int, width: int = 640):
    from tests.photorig import PhotoRig, Scene

    scene = Scene(
        width=width, height=width * 9 // 16, dish=dish, background=bg, tilt_deg=12.0,
        speed_px_per_frame=3.0, noise_sigma=2.0, glare_spots=2, seed=7,
    )  # fmt: skip
    rig = PhotoRig(scene)
    for seq in range(0, 2 * frames, 2):  # the white frames
        f = rig.frame(seq)
        b = f.truth["box_px"]
        yield scene, f.image, ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)


@pytest.mark.parametrize("dish,bg", [("wood", "felt"), ("red", "rack"), ("brass", "black")])
def test_the_first_frame_of_a_photo_session_is_found(dish, bg):
    """No prior, no history: the first white frame's vote, probes and the verification
    of the best candidate fit the frame's budget, so the first frame has its fix."""
    tr = DishTracker()
    for scene, image, truth in _photo_session(dish, bg, 1):
        fix = tr.follow(image, scene.dish_radius_px, None, scene.camera_height_mm)
        assert tr.spent <= tr.cfg.pass_budget
        assert fix.found and math.dist(fix.centre_px, truth) < 2.0, (fix, truth)
