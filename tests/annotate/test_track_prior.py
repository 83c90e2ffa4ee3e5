"""The sweep's /track/dish fixes reach the box stage as each white frame's prior."""

from __future__ import annotations

from pathlib import Path

import pytest
from ann_sim import rewrite

from rig.annotate.source import FrameStream, open_session
from rig.session import channels


def _frames(path: Path) -> list:
    return list(FrameStream(open_session(path)))


def test_each_white_frame_carries_its_own_track_fix(nine_session: Path) -> None:
    fixes = {}
    reader = open_session(nine_session)
    for rec in reader.records((channels.TRACK,)):
        if rec.data.get("found"):
            fixes[rec.data["seq"]] = rec.data
    assert fixes, "the simulated sweep tracks the dish"
    frames = _frames(nine_session)
    carried = {f.seq: f.track for f in frames if f.track is not None}
    # a fix arriving after its frame was complete is dropped, never put on another frame
    assert len(carried) >= 0.9 * len(fixes)
    for seq, (x, y, r) in carried.items():
        d = fixes[seq]
        assert (x, y, r) == pytest.approx((*d["centre_px"], d["radius_px"]))


def test_a_session_without_tracking_reads_the_same_frames(
    nine_session: Path, tmp_path: Path
) -> None:
    bare = rewrite(
        nine_session, tmp_path / "bare.mcap", lambda t, d: None if t == channels.TRACK else d
    )
    with_track, without = _frames(nine_session), _frames(bare)
    assert [f.seq for f in with_track] == [f.seq for f in without]
    assert all(f.track is None for f in without)
    # late fixes create no frames of their own (no image-less frames counted)
    stream = FrameStream(open_session(nine_session))
    list(stream)
    assert stream.meta_without_image == 0


def test_a_fix_the_pose_filter_rejected_is_no_prior(nine_session: Path, tmp_path: Path) -> None:
    """`used` false on a found fix: the sweep's filter gated it out, too far from the
    pose (the tracker on clutter or a neighbour). It is not handed to the box stage,
    which would otherwise take an outline near it over the markers' own."""

    def reject_some(topic: str, d: dict) -> dict:
        if topic == channels.TRACK and d.get("found") and d["seq"] % 4 == 0:
            return {**d, "used": False}
        return d

    marked = rewrite(nine_session, tmp_path / "rejected.mcap", reject_some)
    before = {f.seq: f.track for f in _frames(nine_session) if f.track is not None}
    after = {f.seq: f.track for f in _frames(marked)}
    rejected = [s for s in before if s % 4 == 0]
    assert rejected and all(after[s] is None for s in rejected)
    assert all(after[s] == t for s, t in before.items() if s % 4 != 0)
