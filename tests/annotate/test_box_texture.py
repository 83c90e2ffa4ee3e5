"""The tight box of a textured dish (a real photo of gravel) among clutter: the outline
is not drawn in to a pebble's edge because the pebbles' greys are also seen on the
window's border (a cat photo's fur, a print's grey). The colours round the rays'
origin, inside the dish, are the dish's own and never count as background."""

from __future__ import annotations

import numpy as np
from ann_photo import photo_job

from rig.annotate import tasks
from rig.annotate.boxes import iou
from rig.annotate.outline import _background
from tests.photorig import PhotoRig, Scene


def test_a_tilted_pebbled_dish_among_prints_keeps_its_box() -> None:
    # the bench's photo gravel/clutter/tilt 25 row, its first 16 pairs: with the
    # pebbles' greys taken for background 4 boxes had IoU 0.81-0.90, the trace stopping
    # at a pebble's edge short of the rim on the side facing a grey print
    scene = Scene(dish="gravel", background="clutter", hidden_fraction=0.2, seed=5, tilt_deg=25.0)
    rig = PhotoRig(scene)
    frames = [rig.frame(s) for s in range(32)]  # in order: the nuisances' draws are sequential
    ious = []
    for ws in range(0, 31, 2):
        white, uv = frames[ws], frames[ws + 1]
        if uv.truth["grasp_px"] is None:
            continue
        job = photo_job(rig, scene, white, uv)
        out = tasks.process_pair(job)
        assert out.tight is not None and out.tight.box is not None, ws
        ious.append(iou(out.tight.box, white.truth["box_px"]))
    assert len(ious) >= 10
    assert min(ious) >= 0.9, np.round(ious, 3)


def test_the_dish_own_colours_are_never_background() -> None:
    # a window whose border is grey all round, and a dish of the same grey at its centre
    work = np.full((60, 60, 3), 120, np.uint8)
    prof = np.full((4, 5, 3), 120, np.float32)
    assert _background(work, prof).all()
    assert not _background(work, prof, (30.0, 30.0, 20.0)).any()
    # colours not at the centre stay background
    work[25:36, 25:36] = (30, 200, 40)
    assert _background(work, prof, (30.0, 30.0, 20.0)).all()
