"""report/overlays.mcap: foxglove.ImageAnnotations over the session's images.

The schema is checked against a verbatim copy of the one foxglove/schemas publishes
(tests/annotate/data/foxglove_ImageAnnotations.json, schemas/jsonschema at the
commit that renamed `labels` to `texts`); geometry against manifest.csv, the label
files and the session's recorded truth; timing against the session's images.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import jsonschema
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from rig.annotate.overlays import IMAGE_ANNOTATIONS_SCHEMA, TRUTH, UV, WHITE, write_overlays
from rig.annotate.tables import read_dataset
from rig.session import SessionReader
from rig.session import channels as ch

HERE = Path(__file__).resolve().parent
PUBLISHED = json.loads((HERE / "data" / "foxglove_ImageAnnotations.json").read_text())

# Fields the newer foxglove SDK schemas mark required (foxglove-sdk schemas/jsonschema):
# a message carrying all of them is read the same by old and new Foxglove versions.
REQUIRED = {
    "top": {"circles", "points", "texts"},
    "circles": {"timestamp", "position", "diameter", "thickness", "fill_color", "outline_color"},
    "points": {
        "timestamp",
        "type",
        "points",
        "outline_color",
        "outline_colors",
        "fill_color",
        "thickness",
    },
    "texts": {"timestamp", "position", "text", "font_size", "text_color", "background_color"},
}


def _read(path: Path) -> tuple[dict[str, dict[int, dict]], dict[str, str], list]:
    by_topic: dict[str, dict[int, dict]] = defaultdict(dict)
    schemas: dict[str, str] = {}
    raw = []
    with path.open("rb") as f:
        reader = make_reader(f)  # a complete file with a summary, as Foxglove reads it
        for schema, channel, m in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            schemas[channel.topic] = schema.name
            msg = json.loads(m.data)
            assert m.log_time not in by_topic[channel.topic], "one message per image and topic"
            by_topic[channel.topic][m.log_time] = msg
            raw.append((schema, msg))
    return by_topic, schemas, raw


def _images(session: Path) -> dict[int, int]:
    """seq -> the image's own timestamp (ns), read with the plain reader."""
    out = {}
    for r in SessionReader(session).records([ch.IMAGE], raw_image_data=True):
        ts = r.data["timestamp"]
        out[r.data["seq"]] = ts["sec"] * 10**9 + ts["nsec"]
    return out


@pytest.fixture(scope="module")
def nine_overlays(nine_run, nine_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("ov_nine")
    (res,) = write_overlays(nine_run[1], [nine_session], out)
    return res, nine_run, nine_session


def test_schema_is_the_published_one_verbatim():
    assert IMAGE_ANNOTATIONS_SCHEMA == PUBLISHED


def test_every_message_validates_against_the_published_schema(nine_overlays):
    res, _, _ = nine_overlays
    _, schemas, raw = _read(res.path)
    assert set(schemas.values()) == {"foxglove.ImageAnnotations"}
    validator = jsonschema.Draft202012Validator(PUBLISHED)
    for schema, msg in raw:
        assert json.loads(schema.data) == PUBLISHED  # what the file carries
        validator.validate(msg)
        assert set(msg) == REQUIRED["top"]
        for kind in ("circles", "points", "texts"):
            for a in msg[kind]:
                assert REQUIRED[kind] <= set(a), kind
        assert msg["circles"] or msg["points"] or msg["texts"]


def test_one_message_per_image_per_topic_at_exactly_its_timestamp(nine_overlays):
    res, _, session = nine_overlays
    by_topic, _, _ = _read(res.path)
    images = _images(session)
    stamps = set(images.values())
    assert set(by_topic) == {WHITE, UV, TRUTH}
    for topic, msgs in by_topic.items():
        # Foxglove's sync shows an image only when every annotation topic has its time
        assert set(msgs) == stamps, topic
        for log_time, msg in msgs.items():
            for kind in ("circles", "points", "texts"):
                for a in msg[kind]:
                    ts = a["timestamp"]
                    assert ts["sec"] * 10**9 + ts["nsec"] == log_time


def _drawn(msg: dict) -> bool:
    return bool(msg["texts"])


def test_every_pair_seen_is_drawn_on_both_frames_with_keep_or_drop(nine_overlays):
    res, (summary, root), session = nine_overlays
    by_topic, _, _ = _read(res.path)
    images = _images(session)
    ds = read_dataset(root)
    # every row of manifest.csv and dropped.csv (pairs, and UV frames left unpaired)
    assert res.pairs == len(ds.manifest) + len(ds.dropped) >= summary["pairs_seen"]
    for r in ds.manifest.to_dict("records"):
        for topic, seq in ((WHITE, r["white_seq"]), (UV, r["uv_seq"])):
            msg = by_topic[topic][images[seq]]
            text = " ".join(t["text"] for t in msg["texts"])
            assert "keep" in text and r["keep_reason"] in text
    for r in ds.dropped.to_dict("records"):
        for topic, seq in ((WHITE, r["white_seq"]), (UV, r["uv_seq"])):
            if seq is None or seq != seq:
                continue
            msg = by_topic[topic][images[int(seq)]]
            text = " ".join(t["text"] for t in msg["texts"])
            assert f"drop: {r['reason']}" in text
    # frames in no pair get an empty placeholder on the pair topics: nothing drawn
    paired_white = set(ds.manifest["white_seq"]) | set(ds.dropped["white_seq"].dropna())
    for seq, ns in images.items():
        if seq not in paired_white:
            assert not _drawn(by_topic[WHITE][ns])


def test_geometry_matches_the_dataset_shifted_to_foxglove_pixel_corners(nine_overlays):
    res, (_, root), session = nine_overlays
    by_topic, _, _ = _read(res.path)
    images = _images(session)
    ds = read_dataset(root)
    meta = SessionReader(session).metadata()[ch.META_CAMERA]
    w, h = int(meta["width"]), int(meta["height"])
    checked = 0
    for r in ds.manifest.to_dict("records"):
        msg = by_topic[WHITE][images[r["white_seq"]]]
        (circle,) = msg["circles"]
        assert circle["position"]["x"] == pytest.approx(r["grasp_x"] + 0.5, abs=1e-6)
        assert circle["position"]["y"] == pytest.approx(r["grasp_y"] + 0.5, abs=1e-6)
        loops = [p for p in msg["points"] if p["type"] == 2]
        xs = sorted({p["x"] for p in loops[0]["points"]})
        ys = sorted({p["y"] for p in loops[0]["points"]})
        assert xs == pytest.approx([r["box_x0"] + 0.5, r["box_x1"] + 0.5], abs=1e-6)
        assert ys == pytest.approx([r["box_y0"] + 0.5, r["box_y1"] + 0.5], abs=1e-6)
        # keypoints from the YOLO label file, a colour each and a name each
        stem = Path(r["image"]).stem
        row = (root / "labels" / r["split"] / f"{stem}.txt").read_text().split()[5:]
        kps = [
            (float(row[i]) * w, float(row[i + 1]) * h) for i in range(0, 27, 3) if row[i + 2] != "0"
        ]
        (pts,) = [p for p in msg["points"] if p["type"] == 1]
        got = [(p["x"] - 0.5, p["y"] - 0.5) for p in pts["points"]]
        assert [v for xy in got for v in xy] == pytest.approx(
            [v for xy in kps for v in xy], abs=1e-6
        )
        assert len(pts["outline_colors"]) == len(got)
        assert len({json.dumps(c, sort_keys=True) for c in pts["outline_colors"]}) == len(got)
        names = {t["text"] for t in msg["texts"]}
        assert r["keypoints_visible"] == len(got)
        assert len(names & {"rim_0_index", "rim_1", "rim_2", "rim_3", "grasp"}) >= 1
        checked += 1
    assert checked > 20


def test_truth_is_drawn_where_it_was_recorded(nine_overlays):
    res, _, session = nine_overlays
    by_topic, _, _ = _read(res.path)
    images = _images(session)
    n = 0
    for r in SessionReader(session).records([ch.TRUTH]):
        msg = by_topic[TRUTH][images[r.data["seq"]]]
        g = r.data["grasp_px"]
        big = [c for c in msg["circles"] if c["diameter"] == 10.0]
        if g is None:
            assert not big
            continue
        (c,) = big
        assert (c["position"]["x"], c["position"]["y"]) == pytest.approx(
            (g[0] + 0.5, g[1] + 0.5), abs=1e-9
        )
        n += 1
    assert n > 100


def test_annotate_cli_writes_the_overlays(grasp_session, tmp_path):
    from rig.cli import main

    out = tmp_path / "ds"
    r = CliRunner().invoke(main, ["annotate", str(grasp_session), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    path = out / "report" / "overlays.mcap"
    assert f"overlays: {path}" in r.output
    by_topic, _, _ = _read(path)
    assert set(by_topic) == {WHITE, UV, TRUTH}
    ds = read_dataset(out)
    drawn = sum(1 for m in by_topic[WHITE].values() if _drawn(m))
    assert drawn == len(ds.manifest) + ds.dropped["white_seq"].notna().sum() > 0


def test_overlays_from_the_annotation_pass_are_those_read_from_the_session(nine_session, tmp_path):
    """`rig annotate` gathers the overlays' sources in its own pass over the session
    (ImageIndex) instead of reading it again: the same messages, byte for byte."""
    from rig.annotate.pipeline import Annotator, Options

    ds = tmp_path / "ds"
    ann = Annotator(Options(out=ds, workers=0), index_images=True)
    ann.run([nine_session])
    assert set(ann.images) == {str(nine_session)}
    (folded,) = write_overlays(ds, [nine_session], tmp_path / "a", indexes=ann.images)
    (read,) = write_overlays(ds, [nine_session], tmp_path / "b")
    for index in ann.images.values():
        index.close()

    def messages(p: Path) -> list[tuple[str, int, int, bytes]]:
        with p.open("rb") as f:
            return [
                (c.topic, m.log_time, m.sequence, m.data)
                for _, c, m in make_reader(f).iter_messages()
            ]

    assert folded.images == read.images and folded.pairs == read.pairs
    got = messages(folded.path)
    assert got == messages(read.path)
    assert {t for t, *_ in got} == {WHITE, UV, TRUTH}
