"""The tight box's outline (rig.annotate.outline, via boxes.tight_box), proven on material
it was not tuned to: tilted disks rendered here at 8x supersampling with their exact
boxes, and the photo-based sessions of tests/photorig (scikit-image photographs)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.annotate import tasks
from rig.annotate.boxes import contain_points, iou, tight_box, track_silhouette
from rig.annotate.markers import DEFAULT_MARKER_RADIUS_MM, ColourModel, MarkerLimits
from rig.annotate.outline import fit_outline

SS = 8  # supersampling of the rendered disks


def tilted_disk(
    size: tuple[int, int],
    ellipse: tuple[float, float, float, float, float],
    background: np.ndarray | tuple[int, int, int],
    dish_bgr: tuple[int, int, int] = (225, 228, 232),
    noise: float = 2.0,
    seed: int = 0,
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """A shaded elliptic disk (a tilted dish seen from above) and its exact box, pixel
    centres at integers."""
    w, h = size
    cx, cy, a, b, deg = ellipse
    if isinstance(background, np.ndarray):
        img = background.copy()
    else:
        img = np.empty((h, w, 3), np.uint8)
        img[:] = background
    # only a window around the disk is rendered supersampled
    x0, y0 = int(max(0, math.floor(cx - a - 3))), int(max(0, math.floor(cy - a - 3)))
    x1, y1 = int(min(w, math.ceil(cx + a + 4))), int(min(h, math.ceil(cy + a + 4)))
    big = cv2.resize(
        img[y0:y1, x0:x1], ((x1 - x0) * SS, (y1 - y0) * SS), interpolation=cv2.INTER_NEAREST
    )
    ox, oy = cx - x0, cy - y0
    centre = (int(round((ox * SS + (SS - 1) / 2) * 16)), int(round((oy * SS + (SS - 1) / 2) * 16)))
    axes = (int(round(a * SS * 16)), int(round(b * SS * 16)))
    mask = np.zeros(big.shape[:2], np.uint8)
    cv2.ellipse(mask, centre, axes, deg, 0, 360, 255, -1, cv2.LINE_8, 4)  # 4 sub-pixel bits
    # shading: darker toward the rim (a curved wall lit from above)
    yy, xx = np.mgrid[0 : big.shape[0], 0 : big.shape[1]].astype(np.float32)
    t = math.radians(deg)
    px, py = (xx - (SS - 1) / 2) / SS - ox, (yy - (SS - 1) / 2) / SS - oy
    u = px * math.cos(t) + py * math.sin(t)
    v = -px * math.sin(t) + py * math.cos(t)
    d = np.clip(np.hypot(u / a, v / b), 0, 1)
    shade = (0.55 + 0.45 * np.sqrt(1 - d * d))[..., None]
    dish = (shade * np.array(dish_bgr, np.float32)).astype(np.uint8)
    big = np.where(mask[..., None] > 0, dish, big)
    img[y0:y1, x0:x1] = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    if noise > 0:
        rng = np.random.default_rng(seed)
        img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    hx = math.hypot(a * math.cos(t), b * math.sin(t))
    hy = math.hypot(a * math.sin(t), b * math.cos(t))
    return img, (cx - hx, cy - hy, cx + hx, cy + hy)


def rack(size: tuple[int, int], pitch: int = 34, bar: int = 7) -> np.ndarray:
    w, h = size
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (32, 30, 28)
    for x in range(5, w, pitch):
        img[:, x : x + bar] = (140, 130, 120)
    for y in range(9, h, pitch):
        img[y : y + bar, :] = (140, 130, 120)
    return img


BACKGROUNDS = {
    "green": (40, 140, 55),
    "black": (22, 22, 24),
    "rack": None,
}


@pytest.mark.parametrize("bg", sorted(BACKGROUNDS))
def test_box_of_a_rendered_tilted_disk_within_1_px(bg):
    W, H = 640, 360
    rng = np.random.default_rng(3)
    for i in range(6):
        r = float(rng.uniform(45, 75))
        tilt = math.radians(float(rng.uniform(0, 20)))
        e = (
            float(rng.uniform(180, 460)),
            float(rng.uniform(120, 240)),
            r,
            r * math.cos(tilt),
            float(rng.uniform(0, 180)),
        )
        back = rack((W, H)) if BACKGROUNDS[bg] is None else BACKGROUNDS[bg]
        img, truth = tilted_disk((W, H), e, back, seed=i)
        grasp = (e[0] + 4.0, e[1] - 3.0)
        res = tight_box(img, 1.0, [grasp], r * float(rng.uniform(0.9, 1.1)), (W, H))
        assert res.box is not None, res.reason
        err = max(abs(p - q) for p, q in zip(res.box, truth, strict=True))
        assert err <= 1.0, (bg, i, res.box, truth)


def test_box_at_a_reduced_decode_within_1_px():
    W, H = 1280, 720
    img, truth = tilted_disk((W, H), (640.3, 350.7, 110.0, 100.0, 30.0), (40, 140, 55))
    half = cv2.resize(img, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    res = tight_box(half, 2.0, [(650.0, 345.0)], 105.0, (W, H))
    assert res.box is not None
    assert max(abs(p - q) for p, q in zip(res.box, truth, strict=True)) <= 1.0


def test_background_beyond_a_margin_changes_nothing():
    """Anything drawn farther than 0.75 radius outside the dish's outline (the rays look
    to 1.7 radii from the centre) moves no edge of the box."""
    W, H = 640, 360
    e = (320.4, 180.2, 60.0, 54.0, 20.0)
    plain, _ = tilted_disk((W, H), e, (40, 140, 55), noise=0)
    ref = fit_outline(plain, 1.0, (322.0, 178.0), 60.0, (W, H))
    assert ref is not None
    yy, xx = np.mgrid[0:H, 0:W]
    far = np.hypot(xx - e[0], yy - e[1]) > e[2] * 1.75
    rng = np.random.default_rng(0)
    for _ in range(4):
        clutter = plain.copy()
        for _ in range(12):
            x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
            col = tuple(int(c) for c in rng.integers(0, 255, 3))
            cv2.rectangle(clutter, (x, y), (x + 60, y + 8), col, -1)
        mixed = np.where(far[..., None], clutter, plain)
        got = fit_outline(mixed, 1.0, (322.0, 178.0), 60.0, (W, H))
        assert got is not None
        assert max(abs(p - q) for p, q in zip(got.box, ref.box, strict=True)) < 1e-6


def _photo_jobs(tmp: Path, **scene_kw: object) -> list[tuple[tasks.PairJob, list[float]]]:
    import json

    from mcap.reader import make_reader

    from tests.photorig import Scene, write_session

    scene = Scene(**scene_kw)  # type: ignore[arg-type]
    path = write_session(tmp / "s.mcap", scene, 24)
    frames: dict[int, dict[str, object]] = {}
    with open(path, "rb") as fh:
        for _, ch, msg in make_reader(fh).iter_messages(
            topics=["/camera/image", "/camera/frame", "/sim/truth"]
        ):
            d = json.loads(msg.data)
            frames.setdefault(int(d["seq"]), {})[ch.topic] = d
    fx = scene.fx_px
    h = scene.camera_height_mm
    lim = MarkerLimits.for_scale(fx / h, DEFAULT_MARKER_RADIUS_MM)
    out = []
    for seq in sorted(frames):
        f, w = frames[seq], frames.get(seq - 1)
        if w is None or f["/camera/frame"]["light"] != "uv":  # type: ignore[index]
            continue
        tw, tu = w["/sim/truth"], f["/sim/truth"]
        if tw["light"] != "white" or tu["light"] != "uv":  # type: ignore[index]
            continue
        job = tasks.PairJob(
            uv_b64=f["/camera/image"]["data"].encode(),  # type: ignore[index]
            white_b64=w["/camera/image"]["data"].encode(),  # type: ignore[index]
            width=scene.width,
            height=scene.height,
            colour=ColourModel.from_catalog(scene.ink_rgb),
            limits=lim,
            layout="grasp",
            k=1,
            tight=True,
            dish_radius_px=scene.dish_radius_px,
        )
        out.append((job, tw["box_px"]))  # type: ignore[index]
    return out


@pytest.mark.parametrize(
    "dish,background,tilt",
    [("cup", "felt", 0.0), ("dark-red", "black", 15.0), ("brass", "rack", 10.0)],
)
def test_photo_sessions_boxes_hold_the_dish_and_its_markers(tmp_path, dish, background, tilt):
    ious = []
    for job, truth in _photo_jobs(tmp_path, dish=dish, background=background, tilt_deg=tilt):
        r = tasks.process_pair(job)
        if r.tight is None or r.tight.box is None:
            continue
        b = r.tight.box
        for m in r.markers:
            assert b[0] <= m.x - 0.5 and m.x + 0.5 <= b[2], (m, b)
            assert b[1] <= m.y - 0.5 and m.y + 0.5 <= b[3], (m, b)
        ious.append(iou(b, truth))
    assert len(ious) >= 6
    assert min(ious) >= 0.9, ious


def test_contain_points_grows_the_box_to_every_point():
    b = contain_points((10.0, 10.0, 20.0, 20.0), [(25.0, 15.0), (5.2, 30.0)], 100, 100)
    assert b == pytest.approx((4.7, 10.0, 25.5, 30.5))


def test_track_prediction_gives_the_silhouette_and_falls_back_to_its_circle():
    W, H = 640, 360
    e = (300.6, 170.2, 62.0, 57.0, 35.0)
    img, truth = tilted_disk((W, H), e, (40, 140, 55))
    # the track's prediction: a few px off, its radius 8 % off
    sil = track_silhouette(img, 1.0, (305.0, 167.0, 56.0), 60.0, (W, H))
    assert sil is not None and sil.support > 0.5
    assert max(abs(p - q) for p, q in zip(sil.box, truth, strict=True)) <= 1.0
    assert sil.contains(e[0], e[1])
    # nothing to see (the dish is the background's colour): the predicted circle itself
    blank = np.full((H, W, 3), 128, np.uint8)
    sil = track_silhouette(blank, 1.0, (305.0, 167.0, 56.0), 60.0, (W, H))
    assert sil is not None and sil.support == 0.0
    assert sil.box == pytest.approx((249.0, 111.0, 361.0, 223.0))
    # a track whose radius is not the dish's at this height is not used
    assert track_silhouette(img, 1.0, (305.0, 167.0, 20.0), 60.0, (W, H)) is None


def test_one_conics_plausibility_is_the_batch_decision() -> None:
    """_plausible of one conic (Python floats) decides as the vectorised _shape does."""
    from rig.annotate import outline as o

    rng = np.random.default_rng(3)
    for rw in (20.0, 67.0):
        cons = []
        for _ in range(3000):
            cx, cy = rng.normal(0, 0.4 * rw, 2)
            a, b = rng.uniform(0.3, 1.6, 2) * rw
            cons.append(o._conic_of(((cx, cy), (2 * a, 2 * b), rng.uniform(0, 180)))[0])
        cons += list(rng.normal(0, 1e-3, (300, 5)))  # mostly no ellipse at all
        batch = o._plausible(np.array(cons), rw)
        one = [o._plausible(c[None, :], rw)[0] for c in cons]
        assert list(batch) == one
        assert 0 < batch.sum() < len(cons)
