"""Every label against /sim/truth on simulated sessions with noise on (issue 5 item 9)."""

from __future__ import annotations

import csv
import hashlib
import math
from pathlib import Path

import cv2
import pytest
from ann_sim import rewrite, run

from rig.annotate.boxes import iou
from rig.annotate.dedup import DedupConfig
from rig.session import SessionReader, channels


def truth_by_seq(path: Path) -> dict[int, dict]:
    return {r.data["seq"]: r.data for r in SessionReader(path).records([channels.TRUTH])}


def manifest(out: Path) -> list[dict[str, str]]:
    with (out / "manifest.csv").open() as f:
        return list(csv.DictReader(f))


# --- accuracy -----------------------------------------------------------------------------


def test_grasp_error_against_truth(nine_run):
    s, _ = nine_run
    g = s["accuracy"]["grasp_error_px"]
    assert g["n"] >= 100
    assert g["median"] <= 0.5
    assert g["p99"] <= 2.0


def test_every_label_matches_the_white_frames_truth(nine_run, nine_session):
    _, out = nine_run
    truth = truth_by_seq(nine_session)
    rows = manifest(out)
    assert len(rows) >= 30
    for row in rows:
        t = truth[int(row["white_seq"])]
        assert t["light"] == "white" and truth[int(row["uv_seq"])]["light"] == "uv"
        if (
            t["grasp_px"] is None
        ):  # the ink was covered from this very frame on: no truth to compare
            continue
        gx, gy = float(row["grasp_x"]), float(row["grasp_y"])
        assert math.hypot(gx - t["grasp_px"][0], gy - t["grasp_px"][1]) < 3.0, row
        box = [float(row[k]) for k in ("box_x0", "box_y0", "box_x1", "box_y1")]
        assert iou(box, t["box_px"]) > 0.5, row


def test_no_marker_where_the_ink_is_hidden(nine_run):
    h = nine_run[0]["accuracy"]["hidden_ink"]
    assert h["frames_with_all_ink_hidden"] >= 10  # the fixture covers the ink in some blocks
    assert h["markers_found_on_those"] == 0
    assert h["hidden_keypoints_checked"] >= 100
    assert h["hidden_keypoints_labelled"] == 0


def test_tight_box_iou(nine_run, grasp_run):
    for s, _ in (nine_run, grasp_run):
        b = s["accuracy"]["box_iou"]
        assert b["n"] >= 100 and b["median"] >= 0.9
        assert (
            b["median"] > s["accuracy"]["square_box_iou"]["median"]
        )  # tighter than the old squares


def test_keypoint_order(nine_run):
    k = nine_run[0]["accuracy"]["keypoints"]
    assert k["visible"] >= 500
    assert k["order_accuracy"] >= 0.99
    assert k["recall"] >= 0.9


def test_dedup_against_truth(grasp_run):
    d = grasp_run[0]["accuracy"]["dedup_vs_truth"]
    assert d["moved_more_than_threshold"] >= 15 and d["not_moved"] >= 50
    assert d["kept_fraction_of_moved"] == 1.0
    assert d["dropped_fraction_of_not_moved"] >= 0.95


def test_motion_compensation_is_what_makes_it_sub_pixel(nine_run):
    a = nine_run[0]["accuracy"]
    assert (
        a["grasp_error_px_without_motion_compensation"]["median"]
        > 4 * a["grasp_error_px"]["median"]
    )


# --- the dataset --------------------------------------------------------------------------


def test_yolo_pose_dataset_is_well_formed(nine_run):
    s, out = nine_run
    lines = (out / "data.yaml").read_text().splitlines()
    assert not any(line.startswith("path:") for line in lines)
    assert "kpt_shape: [9, 3]" in lines and "flip_idx: [0, 3, 2, 1, 4, 7, 6, 5, 8]" in lines
    n = 0
    for split in ("train", "val", "test"):
        for img in (out / "images" / split).glob("*.jpg"):
            n += 1
            lab = out / "labels" / split / (img.stem + ".txt")
            rows = [r.split() for r in lab.read_text().splitlines()]
            assert len(rows) == 1
            cols = rows[0]
            assert len(cols) == 5 + 27 and cols[0] == "3"
            coords = [float(c) for c in cols[1:5]] + [
                float(cols[5 + 3 * i + j]) for i in range(9) for j in (0, 1)
            ]
            assert all(0.0 <= v <= 1.0 for v in coords)
            assert all(cols[5 + 3 * i + 2] in ("0", "2") for i in range(9))
            assert all(
                cols[5 + 3 * i : 8 + 3 * i] == ["0", "0", "0"]
                for i in range(9)
                if cols[7 + 3 * i] == "0"
            )
    assert n == s["pairs_kept"] == len(manifest(out))
    assert sum(s["splits"].values()) == n
    assert (
        s["pairs_seen"]
        == s["pairs_kept"] + s["pairs_dropped"]
        == s["pairs_kept"] + sum(s["dropped_by_reason"].values())
    )
    first = manifest(out)[0]
    assert (out / first["image"]).exists() and first["session"] == "nine"


def test_coco_and_report(nine_run):
    s, out = nine_run
    import json

    total = 0
    for split in s["splits"]:
        d = json.loads((out / "annotations" / f"{split}.json").read_text())
        total += len(d["annotations"])
        for im in d["images"]:
            assert (out / im["file_name"]).exists()
    assert total == s["pairs_kept"]
    for png in ("report/contact_sheet.png", "report/coverage.png"):
        img = cv2.imread(str(out / png))
        assert img is not None and img.shape[0] > 50
    cov = s["coverage"]
    assert 0 < cov["view_coverage"] <= 1 and 0 <= cov["dataset_coverage"] <= 1
    assert cov["bins"] > 0 and cov["k"] >= 1


def test_every_drop_says_why(nine_run):
    _, out = nine_run
    with (out / "dropped.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows
    names = {r["image"].split("/")[-1].removesuffix(".jpg") for r in manifest(out)}
    for r in rows:
        assert r["reason"]
        if r["reason"] == "duplicate":
            assert r["duplicate_of"] in names  # a kept pair


# --- robustness ---------------------------------------------------------------------------


def test_session_without_reliable_light_labels_annotates_the_same(
    grasp_session, grasp_run, tmp_path
):
    def scramble(topic, d):
        if topic == channels.FRAME:
            d["light"], d["light_source"] = "white", "guessed"  # wrong for half the frames
        return d

    bad = rewrite(grasp_session, tmp_path / "unlabelled.mcap", scramble)
    s = run([bad], tmp_path / "ds")
    good = grasp_run[0]
    assert s["frames_by_label"] == {"unlabelled": 300}
    assert abs(s["pairs_kept"] - good["pairs_kept"]) <= 2
    assert s["accuracy"]["grasp_error_px"]["median"] <= 0.5
    nometa = rewrite(
        grasp_session, tmp_path / "nometa.mcap", lambda t, d: None if t == channels.FRAME else d
    )
    s2 = run([nometa], tmp_path / "ds2", light="image")
    assert abs(s2["pairs_kept"] - good["pairs_kept"]) <= 2


def test_mixed_frames_from_late_switches_are_caught_by_the_image(tmp_path):
    from ann_sim import record, write_config

    cfg = write_config(tmp_path, sim={"light_jitter_ms": 6.0, "seed": 5})
    # switches requested as each frame is delivered (the scenario of late switches;
    # phase-locked switching would aim them at mid-gap)
    cfg.write_text(cfg.read_text().replace('control = "phase_locked"', 'control = "frame_locked"'))
    p = record(cfg, "rice-bowl", 200, tmp_path / "late.mcap")
    # dedup off: every pair that passed the light checks is judged, not only those
    # that happen to be far enough from the last kept one
    s = run([p], tmp_path / "ds", dedup=DedupConfig(enabled=False))
    reasons = s["dropped_by_reason"]
    from rig.session import SessionReader
    from rig.session import channels as ch

    # the capture checks every frame's rows too (rig.lighting.rows): most mixed frames
    # arrive labelled mixed, and annotation's own image check catches what is left
    labelled = sum(1 for m in SessionReader(p).records([ch.FRAME]) if m.data["light"] == "mixed")
    caught = labelled + sum(n for r, n in reasons.items() if "by its image" in r)
    truth = truth_by_seq(p)
    mixed = sum(1 for t in truth.values() if t["light"] == "mixed")
    assert mixed >= 30  # the late switches mix about a third of the frames
    used = [
        (truth[int(r["white_seq"])]["light"], truth[int(r["uv_seq"])]["light"])
        for r in manifest(tmp_path / "ds")
    ]
    assert used
    # Labels from switch timestamps miss every one of these; the image catches all but
    # the faintest (a few percent of one light in the first rows, below noise).
    assert caught >= 10
    slipped = sum(1 for w, u in used if (w, u) != ("white", "uv"))
    assert slipped <= max(1, len(used) // 20), used


def test_truncated_session_annotates_what_is_there(nine_session, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = nine_session.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    s = run([cut], tmp_path / "ds")
    ses = s["sessions"][0]
    assert ses["truncated"] and any("truncated" in w for w in ses["warnings"])
    assert 0 < ses["frames"] < 360 and s["pairs_kept"] > 0


def test_annotation_never_modifies_the_session(grasp_session, tmp_path):
    before = hashlib.sha256(grasp_session.read_bytes()).hexdigest()
    mtime = grasp_session.stat().st_mtime_ns
    run([grasp_session], tmp_path / "ds", calibrate=True)
    assert hashlib.sha256(grasp_session.read_bytes()).hexdigest() == before
    assert grasp_session.stat().st_mtime_ns == mtime


def test_deterministic_and_parallel_equals_inline(grasp_session, grasp_run, tmp_path):
    _, out = grasp_run
    s = run([grasp_session], tmp_path / "par", workers=2, executor="process")
    assert (tmp_path / "par" / "manifest.csv").read_text() == (out / "manifest.csv").read_text()
    for lab in (out / "labels").rglob("*.txt"):
        assert (tmp_path / "par" / lab.relative_to(out)).read_text() == lab.read_text()
    assert s["pairs_kept"] == grasp_run[0]["pairs_kept"]


def test_two_sessions_into_one_dataset(nine_session, grasp_session, tmp_path):
    s = run([nine_session, grasp_session], tmp_path / "ds", split=(0.9, 0.1))
    assert s["task"] == "pose"
    y = (tmp_path / "ds" / "data.yaml").read_text()
    assert '0: "sauce-dish"' in y and '3: "soup-bowl"' in y and "test:" not in y
    classes = {r["class"] for r in manifest(tmp_path / "ds")}
    assert classes == {"0", "3"}
    assert set(s["splits"]) == {"train", "val"}


@pytest.mark.parametrize("mode", ["square"])
def test_square_boxes_follow_the_camera_height(grasp_session, tmp_path, mode):
    s = run([grasp_session], tmp_path / "ds", box=mode)
    assert set(s["sessions"][0]["boxes"]) == {"square"}
    for row in manifest(tmp_path / "ds"):
        assert row["box_mode"] == "square"
        side = 96.0 * 320.0 / float(row["camera_height_mm"])  # sauce-dish box_mm, fx at 640 px
        w = float(row["box_x1"]) - float(row["box_x0"])
        h = float(row["box_y1"]) - float(row["box_y0"])
        assert max(w, h) == pytest.approx(side, abs=0.01) or min(w, h) < side  # clipped at an edge


def test_cocoeval_runs_on_the_export_with_its_sigmas_and_scores_it_perfect(nine_run):
    """pycocotools' own COCOeval, set up as docs/annotation.md says, on the export
    scored against itself: it must run (9 sigmas, not COCO's 17) and give AP 1.0."""
    import contextlib
    import io

    import numpy as np
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    _, out = nine_run
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(out / "annotations" / "train.json"))
    assert gt.getAnnIds()
    results = [{**a, "score": 1.0} for a in gt.loadAnns(gt.getAnnIds())]
    for iou_type in ("keypoints", "bbox"):
        with contextlib.redirect_stdout(io.StringIO()):
            dt = gt.loadRes(results)
            ev = COCOeval(gt, dt, iou_type)
            if iou_type == "keypoints":
                ev.params.kpt_oks_sigmas = np.array(gt.loadCats(gt.getCatIds())[0]["sigmas"])
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        assert ev.stats[0] == pytest.approx(1.0), iou_type


# --- motion compensation after gaps -------------------------------------------------------


def _errors_by_method(session: Path, out: Path) -> dict[str, list[float]]:
    truth = truth_by_seq(session)
    errs: dict[str, list[float]] = {}
    for r in manifest(out):
        g = truth[int(r["white_seq"])].get("grasp_px")
        if g:
            e = math.hypot(float(r["grasp_x"]) - g[0], float(r["grasp_y"]) - g[1])
            errs.setdefault(r["interp"], []).append(e)
    return errs


@pytest.mark.parametrize("box,method", [("auto", "silhouette"), ("square", "odometry")])
def test_isolated_uv_frames_are_carried_by_the_outline_track_or_odometry(
    sparse_session, tmp_path, box, method
):
    import numpy as np

    out = tmp_path / "ds"
    s = run([sparse_session], out, box=box, dedup=DedupConfig(enabled=False))
    errs = _errors_by_method(sparse_session, out)
    assert set(errs) == {method}, errs  # no UV helper within reach: every label by `method`
    raw = s["accuracy"]["grasp_error_px_without_motion_compensation"]["median"]
    med = float(np.median(errs[method]))
    assert raw > 1.0  # the dish moves: leaving it uncompensated would cost this much
    assert med <= 0.4 * raw and med <= 0.8, (med, raw)
    assert s["sessions"][0]["labels_motion_compensation"] == {method: len(errs[method])}


def test_the_first_label_after_hidden_ink_is_extrapolated_not_left_behind(nine_run):
    s, _ = nine_run
    comp = s["sessions"][0]["labels_motion_compensation"]
    assert set(comp) <= {"interpolated", "extrapolated"}, comp  # UV frames on every side
    assert comp.get("extrapolated", 0) >= 2  # the ink is hidden in blocks: there are gaps
    assert s["accuracy"]["grasp_error_px"]["max"] <= 2.0  # none left a frame of motion off


def test_labels_that_cannot_be_compensated_are_kept_out_unless_asked(blind_session, tmp_path):
    s = run([blind_session], tmp_path / "a", box="square")
    assert s["pairs_kept"] == 0 and s["dropped_by_reason"]["uncompensated motion"] > 20
    s = run([blind_session], tmp_path / "b", box="square", keep_uncompensated=True)
    rows = manifest(tmp_path / "b")
    assert rows and {r["interp"] for r in rows} == {"uncompensated"}
    assert "uncompensated motion" not in s["dropped_by_reason"]
