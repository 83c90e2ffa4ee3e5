"""Tight boxes against clutter beside the dish, on real photographs (tests/photorig:
scikit-image's coffee cup on its wooden table, photo prints with white borders lying
on it). The cup's white rim has the colour of a print's border, and its dark outer
wall colours the table's grain has: the box must not take a white border beyond one
side as evidence that the rim on another side is background, nor stop at the complete
white rim where the wall beyond it is seen on part of the outline only (it stopped at
the rim, short of the cup's outer wall: IoU 0.80-0.87, on the bare table too)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rig.annotate.boxes import dish_silhouette, iou, tight_box
from tests.photorig import PhotoRig, Scene
from tests.photorig.photos import _patch, photo

# white frames where the cup lies across a print's white border
FRAMES = (18, 26, 30, 42)


def _box(img: np.ndarray, seed: tuple[float, float], radius: float) -> tuple[float, ...]:
    full = (img.shape[1], img.shape[0])
    sil = dish_silhouette(img, 1.0, seed, radius, full)
    assert sil is not None
    res = tight_box(img, 1.0, [seed], radius, full, first=sil.fit)
    assert res.box is not None, res.reason
    return res.box


def _rigs(dish: str) -> tuple[PhotoRig, PhotoRig]:
    """The dish on the cluttered table, and the same dish on the same table bare (the
    prints taken away, the rails kept)."""
    scene = Scene(dish=dish, background="clutter", seed=5, noise_sigma=0.0)
    cluttered = PhotoRig(scene)
    bare = PhotoRig(scene)
    w, h = scene.width, scene.height
    table = cv2.resize(_patch(photo("coffee"), 400, 0, 200, 200), (w, h)).astype(np.float32)
    rail = max(3, h // 24)
    table[:rail] = cluttered.bg[:rail]
    table[-rail:] = cluttered.bg[-rail:]
    bare.bg = table
    return cluttered, bare


@pytest.fixture(scope="module")
def rigs() -> tuple[PhotoRig, PhotoRig]:
    return _rigs("cup")


@pytest.mark.parametrize("seq", FRAMES)
def test_the_cup_among_prints_and_on_the_bare_table_keeps_its_box(rigs, seq):
    """On the bare table and among the prints alike, the box is the cup's (IoU >= 0.9
    against the truth). Not the same box: where a print lies beyond the cup's rim of
    table-coloured wood, that rim shows, and on the bare table it does not."""
    cluttered, bare = rigs
    radius = cluttered.s.dish_radius_px
    for rig in (bare, cluttered):
        f = rig.frame(seq)
        assert f.light == "white"
        seed = tuple(f.truth["keypoints_px"][0][:2])
        b = _box(f.image, seed, radius)
        assert iou(b, f.truth["box_px"]) >= 0.9, (rig is cluttered, b, f.truth["box_px"])


@pytest.mark.parametrize("seq", (10, 14, 16))
def test_grey_stoneware_beside_a_grey_print_keeps_its_box(seq):
    """The gravel-textured dish (grey pebbles) where it overlaps the grey of a print
    beyond it: its own greys inside are not the print's background (IoU 0.67-0.73 when
    the band's pebbles were matched to the print)."""
    cluttered, _ = _rigs("gravel")
    f = cluttered.frame(seq)
    seed = tuple(f.truth["keypoints_px"][0][:2])
    b = _box(f.image, seed, cluttered.s.dish_radius_px)
    assert iou(b, f.truth["box_px"]) >= 0.95, (b, f.truth["box_px"])
