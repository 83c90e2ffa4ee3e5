import itertools
import math

import cv2
import numpy as np
import pytest
from ann_synth import add_glare, jpeg, white_frame

from rig.annotate.boxes import clip_box, iou, square_box, square_side_px, tight_box
from rig.annotate.dedup import DedupConfig, Deduper, DedupInput
from rig.annotate.split import Balancer, Splitter, achieved, parse_ratios

# --- boxes --------------------------------------------------------------------------------


def test_square_box_from_mm_and_camera_height():
    side = square_side_px(96.0, 640.0, 480.0)
    assert side == pytest.approx(128.0)
    assert square_box((100, 100), side, 640, 360) == pytest.approx((36, 36, 164, 164))
    assert square_box((20, 350), side, 640, 360) == pytest.approx((0, 286, 84, 360))  # clipped
    assert square_box((-500, 100), side, 640, 360) is None


def test_iou_and_clip():
    assert iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(1 / 3)
    assert iou(None, (0, 0, 1, 1)) == 0.0
    assert clip_box((-5, -5, 5, 5), 10, 10) == (0, 0, 5, 5)


@pytest.mark.parametrize(
    "bg,rails,min_iou",
    [
        ((40, 140, 55), False, 0.95),  # green cloth
        ((22, 22, 24), False, 0.95),  # black felt
        ((40, 140, 55), True, 0.95),  # grey rails near the dish
        # a grey background the colour of the dish's shaded rim: the rim is lost (documented)
        ((120, 130, 140), False, 0.90),
    ],
)
def test_tight_box_fits_the_dish(bg, rails, min_iou):
    W, H = 640, 360
    for i, (cx, cy, r) in enumerate(
        [(300.3, 180.6, 70.0), (150.5, 120.2, 45.0), (500.7, 250.1, 90.0)]
    ):
        img = white_frame((W, H), (cx, cy, r), background_bgr=bg, rails=rails, seed=i)
        res = tight_box(img, 1.0, [(cx + 3, cy - 2)], r * 0.9, (W, H))
        truth = (cx - r, cy - r, cx + r, cy + r)
        assert res.box is not None, res.reason
        assert iou(res.box, truth) > min_iou, (res.box, truth)


def test_tight_box_at_reduced_decode_scale():
    W, H = 1280, 720
    cx, cy, r = 600.4, 350.2, 140.0
    img = white_frame((W, H), (cx, cy, r), seed=3)
    half = img.reshape(H // 2, 2, W // 2, 2, 3).mean(axis=(1, 3)).astype(np.uint8)
    res = tight_box(half, 2.0, [(cx, cy)], r, (W, H))
    assert iou(res.box, (cx - r, cy - r, cx + r, cy + r)) > 0.96


@pytest.mark.parametrize("nuisance", ["glare", "fog"])
def test_tight_box_under_glare_and_fog(nuisance):
    """A saturating glare spot over the dish's edge, or a patchy veil of fog: the colour
    region runs into the glare or loses the fogged rim; the edge circle does not."""
    W, H = 640, 360
    cx, cy, r = 300.3, 180.6, 70.0
    img = white_frame((W, H), (cx, cy, r), quality=None, seed=5)
    if nuisance == "glare":
        img = add_glare(img, [(cx - 75, cy - 30, 30.0, 0.95)])
    else:
        rng = np.random.default_rng(6)
        field = cv2.resize(rng.random((8, 14)).astype(np.float32), (W, H), cv2.INTER_CUBIC)
        a = np.clip(field, 0, 1)[..., None] * 0.5
        img = (img * (1 - a) + a * np.array([205, 205, 200], np.float32)).astype(np.uint8)
    img = jpeg(img)
    res = tight_box(img, 1.0, [(cx + 3, cy - 2)], r * 0.9, (W, H))
    assert res.box is not None, res.reason
    assert iou(res.box, (cx - r, cy - r, cx + r, cy + r)) > 0.95, res.box


def test_tight_box_says_why_it_fails():
    img = white_frame((320, 180), None, seed=4)  # no dish at all
    res = tight_box(img, 1.0, [(160, 90)], 30, (320, 180))
    assert res.box is None and res.reason


# --- dedup --------------------------------------------------------------------------------


def item(name, xy, h=500.0, tilt=(0.0, 0.0), thumb=None):
    return DedupInput(name, [xy], h, tilt, thumb, 10.0, 40.0, h / 640.0)


def test_dedup_compares_with_the_last_kept_pair_not_the_previous():
    d = Deduper(DedupConfig(px=8.0, margin_px=0.0))
    kept = []
    for i in range(60):
        dec = d.decide(item(f"p{i}", (100 + 1.3 * i, 50.0)))  # slow drift: 1.3 px per pair
        if dec.keep:
            kept.append(i)
        else:
            assert dec.duplicate_of == f"p{kept[-1]}"
            assert "duplicate" in dec.reason
    steps = np.diff(kept)
    assert (steps * 1.3 >= 8.0 - 1e-9).all() and (steps * 1.3 < 8.0 + 1.3).all()


def test_dedup_margin_keeps_pairs_just_under_the_threshold():
    d = Deduper(DedupConfig(px=8.0, margin_px=0.5))
    d.decide(item("a", (0.0, 0.0)))
    assert d.decide(item("b", (7.6, 0.0))).keep
    assert not d.decide(item("c", (7.6 + 7.4, 0.0))).keep


def test_dedup_in_mm_on_the_platform():
    d = Deduper(DedupConfig(px=100.0, mm=5.0, margin_px=0.0))
    d.decide(item("a", (0.0, 0.0), h=640.0))  # 1 mm per px
    assert not d.decide(item("b", (4.9, 0.0), h=640.0)).keep
    assert d.decide(item("c", (5.1, 0.0), h=640.0)).keep


def test_dedup_keeps_on_rig_state_changes():
    d = Deduper(DedupConfig(px=8.0, height_mm=10.0, tilt_deg=2.0))
    d.decide(item("a", (0.0, 0.0), h=500.0))
    assert not d.decide(item("b", (0.0, 0.0), h=505.0)).keep
    dec = d.decide(item("c", (0.0, 0.0), h=511.0))
    assert dec.keep and "height" in dec.reason
    dec = d.decide(item("d", (0.0, 0.0), h=511.0, tilt=(2.5 * math.cos(1), 2.5 * math.sin(1))))
    assert dec.keep and "tilt" in dec.reason


def test_dedup_keeps_when_the_scene_changed_away_from_the_dish():
    rng = np.random.default_rng(0)
    base = rng.integers(60, 70, (54, 96), dtype=np.uint8)
    d = Deduper(DedupConfig(px=8.0))
    d.decide(item("a", (480.0, 270.0), thumb=base))
    noisy = np.clip(base.astype(int) + rng.integers(-3, 4, base.shape), 0, 255).astype(np.uint8)
    assert not d.decide(item("b", (480.0, 270.0), thumb=noisy)).keep
    hand = base.copy()
    hand[2:14, 2:20] = 200  # a hand in a corner, far from the dish
    dec = d.decide(item("c", (480.0, 270.0), thumb=hand))
    assert dec.keep and "white frame changed" in dec.reason
    near = hand.copy()
    near[25:30, 46:50] = 10  # a change on the dish itself is not a scene change
    assert not d.decide(item("d", (480.0, 270.0), thumb=near)).keep


def test_dedup_keeps_when_a_keypoint_appears_if_asked():
    d0 = Deduper(DedupConfig(px=8.0))
    d0.decide(DedupInput("a", [None, (10.0, 10.0)], 500, None, None, 1, 40))
    assert not d0.decide(DedupInput("b", [(50.0, 10.0), (10.0, 10.0)], 500, None, None, 1, 40)).keep
    d = Deduper(DedupConfig(px=8.0, on_visibility=True))
    d.decide(DedupInput("a", [None, (10.0, 10.0)], 500, None, None, 1, 40))
    dec = d.decide(DedupInput("b", [(50.0, 10.0), (10.0, 10.0)], 500, None, None, 1, 40))
    assert dec.keep and "appeared" in dec.reason


# --- split --------------------------------------------------------------------------------


def test_parse_ratios():
    assert parse_ratios("0.8,0.1,0.1") == pytest.approx((0.8, 0.1, 0.1))
    assert parse_ratios("8,2") == pytest.approx((0.8, 0.2))
    for bad in ("a,b", "0.5,-0.5", "0,0", "0.2,0.2,0.2,0.4"):
        with pytest.raises(ValueError):
            parse_ratios(bad)


def test_time_blocks_give_exact_proportions_and_keep_blocks_together():
    s = Splitter((0.8, 0.1, 0.1), seed=7, block_s=2.0)
    got = [s.block("sess", 2.0 * b + 0.5) for b in range(200)]
    assert got.count("train") == 160 and got.count("val") == 20 and got.count("test") == 20
    for b in range(200):
        ts = [2.0 * b + x for x in (0.0, 0.7, 1.99)]
        assert len({s.block("sess", t) for t in ts}) == 1


def test_split_is_seeded_and_reproducible():
    a = [Splitter(seed=1).block("s", t) for t in np.arange(0, 100, 0.5)]
    b = [Splitter(seed=1).block("s", t) for t in np.arange(0, 100, 0.5)]
    c = [Splitter(seed=2).block("s", t) for t in np.arange(0, 100, 0.5)]
    assert a == b and a != c


def test_cells_keep_a_place_on_one_side():
    s = Splitter((0.7, 0.3), seed=3, by="cell", cell_mm=100)
    assert s.assign("x", 0.0, (12.0, 30.0)) == s.assign("y", 99.0, (88.0, 95.0))
    names = {s.cell(x, y) for x in range(-500, 500, 100) for y in range(-500, 500, 100)}
    assert names == {"train", "val"}


@pytest.mark.parametrize("ratios", [(0.8, 0.1, 0.1), (0.7, 0.3), (0.6, 0.2, 0.2)])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_sessions_of_10_s_and_more_land_within_5_points(ratios, seed):
    for duration in (10.0, 13.3, 20.0, 31.0, 45.0, 60.0, 300.0):
        s = Splitter(ratios, seed=seed).for_duration(duration)
        got = [s.block("sess", t) for t in np.arange(0, duration, 1 / 15)]  # 15 labels/s
        for name, r in zip(("train", "val", "test"), ratios, strict=False):
            assert abs(got.count(name) / len(got) - r) <= 0.05, (duration, name)
        assert achieved({n: got.count(n) for n in set(got)}, ratios) is None
        # blocks stay whole: neighbours in time share a split except at block edges
        changes = sum(1 for a, b in itertools.pairwise(got) if a != b)
        assert changes <= duration / s.block_s


def test_unknown_length_keeps_2_s_blocks_and_a_short_session_warns():
    s = Splitter((0.8, 0.1, 0.1))
    assert s.for_duration(None) == s and s.for_duration(300.0).block_s == 2.0
    assert s.for_duration(20.0).block_s == 1.0 and s.for_duration(4.0).block_s == 0.5
    w = achieved({"train": 66, "val": 28, "test": 6}, (0.8, 0.1, 0.1))
    assert w is not None and "66/28/6" in w and "80/10/10" in w
    assert achieved({"train": 79, "val": 12, "test": 9}, (0.8, 0.1, 0.1)) is None


@pytest.mark.parametrize("ratios", [(0.8, 0.1, 0.1), (0.7, 0.3), (0.6, 0.2, 0.2)])
def test_kept_labels_thinned_at_random_still_land_within_5_points(ratios):
    """Dedup keeps an uneven subset of pairs: the balancer holds the fractions."""
    for seed in range(12):
        rng = np.random.default_rng(seed)
        for duration in (10.0, 20.0, 30.0, 60.0, 120.0):
            sp = Splitter(ratios, seed=seed).for_duration(duration)
            bal = Balancer(sp)
            got = [
                bal.assign("s", float(t), None, sp)
                for t in np.arange(0, duration, 1 / 15)
                if rng.random() < 0.6
            ]
            for name, r in zip(("train", "val", "test"), ratios, strict=False):
                assert abs(got.count(name) / len(got) - r) <= 0.05, (seed, duration, name)
            assert bal.counts == {n: got.count(n) for n in bal.counts}
    # blocks still go whole to one split, and the seed still matters
    sp = Splitter((0.8, 0.1, 0.1), seed=1).for_duration(60.0)
    a, b = Balancer(sp), Balancer(Splitter((0.8, 0.1, 0.1), seed=2).for_duration(60.0))
    ts = np.arange(0, 60, 1 / 15)
    sa = [a.assign("s", float(t), None, sp) for t in ts]
    sb = [b.assign("s", float(t), None, b.splitter) for t in ts]
    assert sa != sb
    for t, name in zip(ts, sa, strict=True):
        assert sa[int(np.floor(t / sp.block_s) * sp.block_s * 15)] == name
