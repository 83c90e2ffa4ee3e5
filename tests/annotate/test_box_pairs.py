"""Tight boxes on recorded pairs where they went wrong: white and UV frames exactly as
the simulated rig's sweeps recorded them (rig.sim renders them, not the annotator),
with the sweep's /track/dish fix of the white frame and /sim/truth's box
(tests/annotate/data/boxes/pairs.json says what went wrong on each)."""

from __future__ import annotations

import base64
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from rig.annotate import tasks
from rig.annotate.boxes import iou
from rig.annotate.keypoints import RingScale
from rig.annotate.labels import choose_box
from rig.annotate.markers import ColourModel, MarkerLimits

DATA = Path(__file__).parent / "data" / "boxes"
PAIRS: list[dict[str, Any]] = json.loads((DATA / "pairs.json").read_text())


def _job(p: dict[str, Any]) -> tasks.PairJob:
    c = p["colour"]
    ring = p["ring_scale"]
    return tasks.PairJob(
        uv_b64=base64.b64encode((DATA / f"{p['name']}_uv.jpg").read_bytes()),
        white_b64=base64.b64encode((DATA / f"{p['name']}_white.jpg").read_bytes()),
        width=p["width"],
        height=p["height"],
        colour=ColourModel(tuple(c["ink_rgb"]), tuple(c["cast_rgb"]), c["source"]),
        limits=MarkerLimits(**p["limits"]),
        layout=p["layout"],
        k=p["k"],
        tight=True,
        dish_radius_px=p["dish_radius_px"],
        ring_scale=RingScale(**ring) if ring else None,
        track=tuple(p["track"]) if p["track"] else None,
    )


@pytest.mark.parametrize("p", PAIRS, ids=[p["name"] for p in PAIRS])
def test_recorded_pair_gets_a_tight_box(p: dict[str, Any]) -> None:
    out = tasks.process_pair(_job(p))
    assert out.tight is not None and out.tight.box is not None, out.tight
    assert iou(out.tight.box, p["truth_box_px"]) >= 0.95, (out.tight.box, p["truth_box_px"])
    # the silhouette chosen is the one holding every marker found
    assert out.silhouette is not None
    for m in out.markers:
        assert out.silhouette.contains(m.x, m.y, 0.1 * p["dish_radius_px"] + 2.0)


# the recorded track, and tracks off the dish as a tracker's can be (its centre shifted
# by 15 % of its radius, its radius 15 % too large): with these the box the check makes
# again is, on some pairs, farther from the track than the one it checks
TRACKS = [(0.0, 0.0, 1.0), (0.15, 0.0, 1.0), (-0.15, 0.0, 1.0), (0.0, -0.15, 1.0), (0.0, 0.0, 1.15)]


@pytest.mark.parametrize("p", PAIRS, ids=[p["name"] for p in PAIRS])
def test_the_track_check_never_moves_a_box_away_from_the_track(p: dict[str, Any]) -> None:
    job = _job(p)
    without = tasks.process_pair(replace(job, track=None)).tight
    assert without is not None and without.box is not None
    full = (job.width, job.height)
    assert job.track is not None
    x, y, r = job.track
    checked = 0  # tracks the box disagrees with: the check makes it again (the test's case)
    for dx, dy, k in TRACKS:
        track = (x + dx * r, y + dy * r, k * r)
        with_track = tasks.process_pair(replace(job, track=track)).tight
        assert with_track is not None and with_track.box is not None
        off, off_without = (tasks._off_track(b, track, full) for b in (with_track.box, without.box))
        assert off <= off_without, (track, off, off_without)
        checked += off_without > tasks.TRACK_AGREE
    assert checked >= 3


def test_a_rim_meeting_a_rack_bar_is_held_by_the_track() -> None:
    (p,) = [p for p in PAIRS if p["name"].startswith("soup-bowl_rack_7")]
    job = _job(p)
    bare = tasks.process_pair(replace(job, track=None)).tight
    assert bare is not None and bare.box is not None
    assert iou(bare.box, p["truth_box_px"]) < 0.92  # the markers' outline ran onto a bar
    tracked = tasks.process_pair(job).tight
    assert tracked is not None and tracked.box is not None
    assert iou(tracked.box, p["truth_box_px"]) >= 0.95


def test_a_box_holds_its_visible_keypoints_and_ignores_unseen_ones() -> None:
    tight = (100.0, 100.0, 200.0, 200.0)
    pts = [(210.0, 150.0, 2), (150.0, 90.3, 2), (400.0, 400.0, 0)]
    c = choose_box(True, tight, "", (150.0, 150.0), 100.0, 500.0, 500.0, (640, 360), pts)
    assert c.mode == "tight"
    assert c.box == pytest.approx((100.0, 89.8, 210.5, 200.0))
    c = choose_box(True, None, "no outline", (150.0, 150.0), 40.0, 500.0, 500.0, (640, 360), pts)
    assert c.mode == "square" and c.box is not None
    for x, y, v in pts:
        if v:
            assert c.box[0] <= x - 0.5 and x + 0.5 <= c.box[2]
            assert c.box[1] <= y - 0.5 and y + 0.5 <= c.box[3]
    assert c.box[2] < 400.0
