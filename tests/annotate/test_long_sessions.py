"""Long sessions: what annotation keeps per pair must not grow with the session.

The overlays pass is checked on synthetic sessions written through SessionWriter and
datasets written by hand in the format rig's exporter writes (manifest.csv,
dropped.csv, label files): its Python allocations, traced with tracemalloc, at 100 and
at 400 pairs; and its drawings against the rules the pandas tables of the dataset and
the session give (first row naming a seq wins, kept before dropped; the last truth
record of a seq; images in timestamp order, not file order). COCO files assembled from
their spilled parts are the bytes of one json.dumps.
"""

from __future__ import annotations

import csv
import json
import threading
import tracemalloc
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from rig.annotate import overlays, pipeline
from rig.annotate.accuracy import Accuracy
from rig.annotate.export_coco import CocoWriter
from rig.annotate.export_yolo import MANIFEST_FIELDS
from rig.annotate.labels import Label
from rig.annotate.overlays import TRUTH, UV, WHITE, write_overlays
from rig.annotate.summary import SEQS_LISTED, SessionStats
from rig.session import channels as ch
from rig.session.writer import SessionWriter

JPEG = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))[1].tobytes()
W, H = 64, 48


def _session(path: Path, frames: int) -> Path:
    """Alternating white/UV frames with truth, in 16 KB chunks (a reader holds one
    chunk: rig's sweep writes 4 MB ones, a few seconds of frames)."""
    with SessionWriter(path, epoch_ns=0, chunk_size=16 << 10) as w:
        w.metadata(ch.META_SESSION, {"sim": "true"})
        for s in range(frames):
            t = s / 30.0
            light = "white" if s % 2 == 0 else "uv"
            w.write(ch.FRAME, t, {"seq": s, "t": t, "width": W, "height": H, "light": light})
            w.write(
                ch.TRUTH,
                t,
                {
                    "seq": s,
                    "light": light,
                    "grasp_px": [10.0 + s % 7, 20.0],
                    "keypoints_px": [[10.0 + s % 7, 20.0, 2]],
                    "box_px": [1.0, 2.0, 30.0, 40.0],
                },
            )
            w.write_image(t, s, JPEG)
    return path


def _dataset(root: Path, session: str, pairs: int) -> Path:
    """Every even pair kept, every odd one dropped as a duplicate."""
    (root / "labels" / "train").mkdir(parents=True)
    with (
        (root / "manifest.csv").open("w", newline="") as fm,
        (root / "dropped.csv").open("w", newline="") as fd,
    ):
        m, d = csv.writer(fm), csv.writer(fd)
        m.writerow(MANIFEST_FIELDS)
        d.writerow(["session", "white_seq", "uv_seq", "reason", "duplicate_of", "detail"])
        for p in range(pairs):
            ws, us = 2 * p, 2 * p + 1
            if p % 2:
                d.writerow([session, ws, us, "duplicate", f"{session}_{ws - 2:06d}", "moved 1 px"])
                continue
            stem = f"{session}_{ws:06d}"
            row = {k: "" for k in MANIFEST_FIELDS}
            row.update(
                image=f"images/train/{stem}.jpg",
                session=session,
                white_seq=ws,
                uv_seq=us,
                split="train",
                grasp_x="10.125",
                grasp_y="20.500",
                box_x0="1.000",
                box_y0="2.000",
                box_x1="30.000",
                box_y1="40.000",
                box_mode="tight",
                interp="uv-interp",
                keep_reason="moved 9.0 px",
            )
            m.writerow([row[k] for k in MANIFEST_FIELDS])
            (root / "labels" / "train" / f"{stem}.txt").write_text(
                "0 0.5 0.5 0.4 0.4 0.15625 0.42708 2 0.25 0.5 2\n"
            )
    (root / "summary.json").write_text(json.dumps({"sessions": []}))
    return root


def _traced_peak(tmp: Path, pairs: int) -> int:
    ses = _session(tmp / f"s{pairs}.mcap", 2 * pairs)
    ds = _dataset(tmp / f"ds{pairs}", ses.stem, pairs)
    tracemalloc.start()
    try:
        (res,) = write_overlays(ds, [ses])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.pairs == pairs and res.images == 2 * pairs and res.messages == 6 * pairs
    return peak


def test_overlays_memory_does_not_grow_with_pairs(tmp_path, monkeypatch):
    # the MCAP writer holds one chunk (1 MB, ~250 pairs of messages), the session's
    # reader one: smaller here, so that a few hundred pairs show what grows beyond them
    monkeypatch.setattr(overlays, "CHUNK_BYTES", 16 << 10)
    _traced_peak(tmp_path / "warm", 20)  # imports and caches out of the figures
    small = _traced_peak(tmp_path, 100)
    large = _traced_peak(tmp_path, 400)
    # what does grow: packed arrays of image times, seqs and row offsets (~100 bytes a
    # pair held, ~300 while sorted), the writer's index of its (here tiny) chunks:
    # ~600 bytes a pair measured. The pandas tables this replaced held ~37 KB a pair.
    assert large - small < 300 * 1_000, (small, large)


def _read(path: Path) -> dict[str, list[tuple[int, dict]]]:
    out: dict[str, list[tuple[int, dict]]] = {}
    with path.open("rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((m.log_time, json.loads(m.data)))
    return out


def _texts(msg: dict) -> list[str]:
    return [t["text"] for t in msg["texts"]]


def test_overlays_follow_the_tables_rules(tmp_path):
    # file order: frames 2 and 3 recorded after 4 and 5; stamps give the order drawn
    ses = tmp_path / "s.mcap"
    with SessionWriter(ses, epoch_ns=0) as w:
        w.metadata(ch.META_SESSION, {"sim": "true"})
        for s in [0, 1, 4, 5, 2, 3]:
            t = s / 30.0
            w.write(ch.FRAME, t, {"seq": s, "t": t, "width": W, "height": H, "light": "white"})
            w.write(ch.TRUTH, t, {"seq": s, "light": "first", "keypoints_px": []})
            w.write_image(t, s, JPEG)
        # a second truth record of seq 2: the table keyed by seq keeps the last
        w.write(ch.TRUTH, 0.3, {"seq": 2, "light": "last", "keypoints_px": []})
    ds = _dataset(tmp_path / "ds", "s", 3)  # pairs (0,1) kept, (2,3) dropped, (4,5) kept
    with (ds / "dropped.csv").open("a", newline="") as fd:
        # names white 0 again (a kept pair's): the manifest row comes first and wins;
        # a detail with a comma, a quote and a newline survives the CSV
        csv.writer(fd).writerow(["s", 0, "", "again", "", 'a, "b"\nc'])
        csv.writer(fd).writerow(["s", "", 5, "uv frame unpaired", "", 'x, "y"\nz'])
        csv.writer(fd).writerow(["other", 2, 3, "another session", "", ""])
    (res,) = write_overlays(ds, [ses])
    got = _read(res.path)
    assert [ns for ns, _ in got[WHITE]] == [round(s / 30.0 * 1e9) for s in range(6)]
    white = {round(ns * 30 / 1e9): m for ns, m in got[WHITE]}
    uv = {round(ns * 30 / 1e9): m for ns, m in got[UV]}
    truth = {round(ns * 30 / 1e9): m for ns, m in got[TRUTH]}
    assert any(t.startswith("keep s_000000 (train)") for t in _texts(white[0]))
    assert any(t.startswith("drop: duplicate of s_000000") for t in _texts(white[2]))
    assert any(t.startswith("keep s_000004") for t in _texts(uv[5]))  # kept before dropped
    assert not _texts(white[1]) and not _texts(uv[0])
    assert "truth: light last" in _texts(truth[2])
    assert "truth: light first" in _texts(truth[3])
    # the keypoint from the label file, in Foxglove's pixel corners
    (kp,) = [p for p in white[0]["points"] if p["type"] == 1]
    assert kp["points"][0] == {"x": 0.15625 * W + 0.5, "y": 0.42708 * H + 0.5}
    assert res.pairs == 3 + 2  # the other session's row is not this one's


def _label(i: int, split: str) -> Label:
    return Label(
        session="s",
        white_seq=2 * i,
        uv_seq=2 * i + 1,
        t=i / 15,
        class_id=0,
        class_name="soup-bowl",
        width=W,
        height=H,
        grasp=(10.0 + i, 20.0),
        grasp_conf=0.9,
        keypoints=[(10.0 + i, 20.0, 2)],
        kp_conf=[0.9],
        box=(1.0, 2.0, 30.5, 40.25),
        box_mode="tight",
        box_note="",
        camera_height_mm=300.0,
        tilt_deg=0.0,
        tilt_dir_deg=0.0,
        interp="uv-interp",
        keep_reason="moved",
        split=split,
        image=f"images/{split}/s_{2 * i:06d}.jpg",
    )


def test_coco_from_spilled_parts_is_one_json_dumps(tmp_path):
    w = CocoWriter(tmp_path, {0: "soup-bowl"}, ("train", "val"))
    for i in range(25):
        w.add(_label(i, "train" if i % 5 else "val"))
    files = w.finish()
    assert files == ["annotations/train.json", "annotations/val.json"]
    for name in files:
        text = (tmp_path / name).read_text()
        assert json.dumps(json.loads(text)) == text  # the bytes json.dumps writes
    train = json.loads((tmp_path / "annotations/train.json").read_text())
    assert [im["id"] for im in train["images"]] == list(range(1, 21))
    assert [a["image_id"] for a in train["annotations"]] == list(range(1, 21))
    assert train["annotations"][0]["bbox"] == [1.5, 2.5, 29.5, 38.25]
    assert not list(tmp_path.glob("tmp*")), "no spilled part left behind"


def test_coco_with_no_labels_in_a_split_writes_empty_lists(tmp_path):
    w = CocoWriter(tmp_path, {0: "soup-bowl"}, ("train", "val"))
    w.add(_label(0, "train"))
    w.finish()
    val = json.loads((tmp_path / "annotations/val.json").read_text())
    assert val["images"] == [] and val["annotations"] == []


def test_accuracy_figures_from_packed_arrays_are_the_exact_percentiles():
    acc = Accuracy(8.0)
    rng = np.random.default_rng(3)
    errs = rng.gamma(2.0, 0.2, 5000)
    for e in errs:
        acc.pair(
            {"grasp_px": [100.0, 100.0], "keypoints_px": []},
            (100.0 + float(e), 100.0),
            None,
            None,
            None,
            True,
            "moved",
        )
    g = acc.summary()["grasp_error_px"]
    assert g["n"] == 5000
    assert g["median"] == round(float(np.median(errs)), 4)
    assert g["p99"] == round(float(np.percentile(errs, 99)), 4)
    assert acc.grasp_err.itemsize == 8  # packed doubles, not Python floats


def test_camera_drop_seqs_are_capped_but_counted():
    st = SessionStats("p", "n")
    for s in range(3 * SEQS_LISTED):
        st.camera_drop(s, 2)
    assert st.camera_drops == 6 * SEQS_LISTED
    assert len(st.camera_drop_seqs) == SEQS_LISTED
    assert st.to_dict()["dropped_before_seqs"] == list(range(SEQS_LISTED))


class _CountingPool(ThreadPoolExecutor):
    """A thread pool that records the most futures outstanding at once."""

    def __init__(self, workers: int) -> None:
        super().__init__(max_workers=workers)
        self.lock = threading.Lock()
        self.outstanding = self.most = self.submitted = 0

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[no-untyped-def, override]
        with self.lock:
            self.outstanding += 1
            self.submitted += 1
            self.most = max(self.most, self.outstanding)
        fut = super().submit(fn, *args, **kwargs)
        fut.add_done_callback(self._done)
        return fut

    def _done(self, _fut: object) -> None:
        with self.lock:
            self.outstanding -= 1


def test_dispatch_never_queues_the_session(grasp_session, tmp_path, monkeypatch):
    """The reader waits for the pool: jobs outstanding stay within the in-flight window
    (6 x workers pairs, and the frames whose light is being checked) however long the
    session is."""
    pools: list[_CountingPool] = []

    def make(kind: str, workers: int, scheduler: str | None = None) -> _CountingPool:
        pools.append(_CountingPool(workers))
        return pools[-1]

    monkeypatch.setattr(pipeline, "make_executor", make)
    s = pipeline.annotate([grasp_session], pipeline.Options(out=tmp_path / "ds", workers=2))
    (pool,) = pools
    assert s["pairs_seen"] > 100 and pool.submitted >= s["pairs_seen"]
    assert pool.most <= 6 * 2 + 2, pool.most
