"""The sweep on the simulated rig, end to end."""

from __future__ import annotations

import base64
import hashlib
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.config import load_config
from rig.devices import Light
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config


def _sweep(tmp_path, name="s.mcap", dish="soup-bowl", frames=90, progress=None, width=320, **sim):
    cfg = load_config(small_config(tmp_path, width=width, height=width * 9 // 16, **sim))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp_path / name
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True, progress=progress)
    finally:
        rig.close()
    return out, res, rig


def _content_digest(path) -> str:
    """Digest of every message (topic, time, payload): equal sessions, whatever the file date."""
    h = hashlib.sha256()
    for r in SessionReader(path).records():
        h.update(r.topic.encode())
        h.update(str(r.log_time_ns).encode())
        h.update(json.dumps(r.data, sort_keys=True).encode())
    return h.hexdigest()


def test_every_frame_recorded_with_metadata_and_truth(tmp_path):
    out, res, _ = _sweep(tmp_path, frames=90)
    reader = SessionReader(out)
    counts = reader.topics_present()
    assert counts[ch.IMAGE] == counts[ch.FRAME] == counts[ch.TRUTH] == 90
    assert counts[ch.ROBOT] == counts[ch.GUIDE] == counts[ch.TILT] == 90
    assert counts[ch.LIGHTS] >= 90  # one switch per frame plus the final off
    meta = reader.metadata()
    assert meta[ch.META_SESSION]["sim"] == "true"
    assert meta[ch.META_DISH]["name"] == "soup-bowl"
    assert "[camera]" in meta[ch.META_CONFIG]["toml"]
    frames = [r.data for r in reader.records([ch.FRAME])]
    assert [f["seq"] for f in frames] == list(range(90))
    assert all(f["light"] in ch.LIGHT_LABELS for f in frames)
    labels = [f["light"] for f in frames]
    assert labels.count("white") >= 40 and labels.count("uv") >= 40
    assert res.progress.pairs >= 40
    assert not reader.status.truncated


def test_same_seed_same_session_and_other_seed_differs(tmp_path):
    a, _, _ = _sweep(tmp_path, "a.mcap", frames=40)
    b, _, _ = _sweep(tmp_path, "b.mcap", frames=40)
    c, _, _ = _sweep(tmp_path, "c.mcap", frames=40, seed=2)
    assert _content_digest(a) == _content_digest(b)
    assert _content_digest(a) != _content_digest(c)


def test_timestamp_labels_agree_with_truth_except_undetected_mixing(tmp_path):
    out, _, _ = _sweep(tmp_path, frames=120)
    r = SessionReader(out)
    labels = {x.data["seq"]: x.data["light"] for x in r.records([ch.FRAME])}
    truth = {x.data["seq"]: x.data["light"] for x in r.records([ch.TRUTH])}
    for seq, lab in labels.items():
        if truth[seq] != "mixed":
            # a frame truly lit by one light is never labelled as another light
            assert lab in (truth[seq], "mixed"), seq


def test_truth_points_are_where_the_ink_glows(tmp_path):
    """Independent check of the renderer: the brightest ink-green pixels of a UV
    frame sit at the truth grasp point."""
    import cv2

    from rig.session.reader import decode_image_message

    out, _, _ = _sweep(tmp_path, dish="sauce-dish", frames=20, width=640, noise_sigma=0.0)
    r = SessionReader(out)
    truth = {x.data["seq"]: x.data for x in r.records([ch.TRUTH])}
    checked = 0
    for rec in r.records([ch.IMAGE]):
        t = truth[rec.data["seq"]]
        if t["light"] != "uv" or t["grasp_px"] is None:
            continue
        img = cv2.imdecode(
            np.frombuffer(decode_image_message(rec.data), np.uint8), cv2.IMREAD_COLOR
        )
        b, g, rr = (img[..., i].astype(float) for i in range(3))
        green = np.clip(g - np.maximum(b, rr), 0, None)
        ys, xs = np.nonzero(green > 40)
        w = green[ys, xs]
        cx, cy = (xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()
        assert abs(cx - t["grasp_px"][0]) < 1.0 and abs(cy - t["grasp_px"][1]) < 1.0
        checked += 1
    assert checked >= 5


def test_interrupt_stops_everything_and_leaves_a_valid_session(tmp_path):
    fired = []

    def interrupt_at_25(p):
        if p.frames == 25 and not fired:
            fired.append(True)
            raise KeyboardInterrupt

    out, res, rig = _sweep(tmp_path, frames=1000, progress=interrupt_at_25)
    assert res.stopped_by == "interrupt"
    w = rig.sim
    assert w.wheel_cmd == (0.0, 0.0)
    assert w.requested_light == Light.OFF
    assert np.allclose(w.tilt_target, 0.0)
    assert w.guide_target == pytest.approx(w.guide_z)
    # a complete file: the seeking reader (what Foxglove uses) reads its summary
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert {ch.IMAGE, ch.FRAME, ch.TRUTH, ch.EVENT} <= topics
    events = [e.data for e in SessionReader(out).records([ch.EVENT])]
    assert events[-1]["kind"] == "stop" and events[-1]["message"] == "interrupt"
    assert SessionReader(out).topics_present()[ch.IMAGE] == 25


def test_foxglove_image_schema(tmp_path):
    out, _, _ = _sweep(tmp_path, frames=4)
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s for s in summary.schemas.values()}
        for c in summary.channels.values():
            s = schemas[c.schema_id]
            assert s.encoding == "jsonschema" and c.message_encoding == "json"
            if c.topic == ch.IMAGE:
                assert s.name == "foxglove.CompressedImage"
                # the schema foxglove/schemas publishes (schemas/jsonschema/CompressedImage.json)
                image_schema = json.loads(s.data)
                props = image_schema["properties"]
                assert image_schema["type"] == "object"
                assert set(props) == {"timestamp", "frame_id", "data", "format"}
                assert props["timestamp"]["properties"] == {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
                }
                assert props["data"] == {
                    "type": "string",
                    "contentEncoding": "base64",
                    "description": "Compressed image data",
                }
                assert props["frame_id"]["type"] == props["format"]["type"] == "string"
        n = 0
        for _, _channel, message in reader.iter_messages(topics=[ch.IMAGE]):
            msg = json.loads(message.data)
            assert set(msg) >= {"timestamp", "frame_id", "data", "format"}
            assert msg["format"] == "jpeg" and msg["frame_id"] == "camera"
            assert isinstance(msg["timestamp"]["sec"], int)
            assert 0 <= msg["timestamp"]["nsec"] <= 999_999_999
            assert message.log_time == msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"]
            jpeg = base64.b64decode(msg["data"], validate=True)
            assert jpeg[:3] == b"\xff\xd8\xff"  # a JPEG, as format says
            n += 1
        assert n == 4


def test_crash_loses_at_most_the_last_flush(tmp_path):
    """Cut the file as a crash would: everything before the last flush survives."""
    out, _, _ = _sweep(tmp_path, frames=120)  # 4 s of rig time, flushed every 1 s
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    r = SessionReader(cut)
    counts = r.topics_present()
    assert r.status.truncated
    # at least the flushed seconds before the cut survive, frame and image alike
    assert 30 <= counts.get(ch.FRAME, 0) < 120
    assert abs(counts[ch.FRAME] - counts[ch.IMAGE]) <= 1
    assert r.metadata()[ch.META_SESSION]["dish"] == "soup-bowl"


def test_recover_makes_a_crashed_session_whole(tmp_path):
    from click.testing import CliRunner

    from rig.cli import main

    out, _, _ = _sweep(tmp_path, frames=120)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(out.read_bytes()[: out.stat().st_size * 2 // 3])
    with cut.open("rb") as f, pytest.raises(Exception):  # noqa: B017 - any error: no footer
        make_reader(f).get_summary()
    fixed = tmp_path / "fixed.mcap"
    r = CliRunner().invoke(main, ["recover", str(cut), str(fixed)])
    assert r.exit_code == 0, r.output
    assert "cut off" in r.output
    with fixed.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    before = SessionReader(cut).topics_present()
    assert SessionReader(fixed).topics_present() == before
    meta = SessionReader(fixed).metadata()
    assert meta.pop("rig.recovered")["complete"] == "false"  # the fresh CRCs hide nothing
    assert meta == SessionReader(cut).metadata()
