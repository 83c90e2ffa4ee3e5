import json

import pytest

from rig.annotate.export_coco import CocoWriter, oks_sigmas
from rig.annotate.export_yolo import (
    MARKER,
    DatasetError,
    data_yaml,
    prepare_root,
    yaml_names,
    yolo_row,
)
from rig.annotate.keypoints import FLIP_IDX
from rig.annotate.labels import Label


def label(**kw):
    base = dict(
        session="s",
        white_seq=4,
        uv_seq=5,
        t=0.1,
        class_id=3,
        class_name="soup-bowl",
        width=640,
        height=360,
        grasp=(320.0, 180.0),
        grasp_conf=1.0,
        keypoints=[(100.0 + 10 * i, 50.0, 2 if i % 3 else 0) for i in range(9)],
        kp_conf=[1.0] * 9,
        box=(-3.0, 20.0, 700.0, 300.0),
        box_mode="tight",
        split="train",
    )
    base.update(kw)
    return Label(**base)


def test_detect_row():
    cols = yolo_row(label(), pose=False).split()
    assert len(cols) == 5 and cols[0] == "3"
    vals = [float(c) for c in cols[1:]]
    assert all(0.0 <= v <= 1.0 for v in vals)
    assert vals[2] == pytest.approx(1.0)  # clipped to the image


def test_pose_row_has_5_plus_27_columns_and_zeros_for_unseen():
    cols = yolo_row(label(), pose=True).split()
    assert len(cols) == 5 + 27
    kps = [cols[5 + 3 * i : 8 + 3 * i] for i in range(9)]
    for i, (x, y, v) in enumerate(kps):
        if i % 3 == 0:
            assert (x, y, v) == ("0", "0", "0")
        else:
            assert v == "2" and 0 <= float(x) <= 1 and 0 <= float(y) <= 1


def test_grasp_only_label_in_a_pose_dataset_is_kp8():
    # the image centre of a 640x360 frame, pixel centres at integers: (319.5, 179.5)
    lb = label(keypoints=[(319.5, 179.5, 2)], kp_conf=[1.0])
    cols = yolo_row(lb, pose=True).split()
    assert len(cols) == 32
    assert cols[-3:] == ["0.500000", "0.500000", "2"]
    assert cols[5:29] == ["0"] * 24


def test_yolo_coordinates_run_from_the_image_edges():
    # pixel centres at integers: the image spans -0.5 .. W - 0.5; YOLO's 0 .. 1
    whole = label(box=(-0.5, -0.5, 639.5, 359.5), keypoints=[(0.0, 0.0, 2)], kp_conf=[1.0])
    cols = yolo_row(whole, pose=True).split()
    assert cols[1:5] == ["0.500000", "0.500000", "1.000000", "1.000000"]
    assert cols[-3:] == [f"{0.5 / 640:.6f}", f"{0.5 / 360:.6f}", "2"]
    # the last pixel's centre is half a pixel from the right and bottom edges
    corner = label(keypoints=[(639.0, 359.0, 2)], kp_conf=[1.0])
    assert yolo_row(corner, pose=True).split()[-3:] == [
        f"{639.5 / 640:.6f}",
        f"{359.5 / 360:.6f}",
        "2",
    ]
    # any box moves by half a pixel and keeps its size
    b = label(box=(10.0, 20.0, 19.0, 29.0))
    cx, cy, w, h = (float(c) for c in yolo_row(b, pose=False).split()[1:5])
    assert cx * 640 == pytest.approx(15.0, abs=1e-3) and cy * 360 == pytest.approx(25.0, abs=1e-3)
    assert w * 640 == pytest.approx(9.0, abs=1e-3) and h * 360 == pytest.approx(9.0, abs=1e-3)


def test_data_yaml_has_no_relative_path_and_a_valid_pose_spec():
    y = data_yaml({0: "sauce-dish", 3: "soup-bowl"}, ("train", "val", "test"), pose=True)
    lines = y.splitlines()
    assert not any(line.startswith("path:") for line in lines)
    assert (
        "train: images/train" in lines
        and "val: images/val" in lines
        and "test: images/test" in lines
    )
    assert "kpt_shape: [9, 3]" in lines
    assert f"flip_idx: [{', '.join(map(str, FLIP_IDX))}]" in lines
    assert '  3: "soup-bowl"' in lines and '  1: "class1"' in lines  # every index up to the largest
    assert yaml_names({}) == {0: "dish"}
    assert "kpt_shape" not in data_yaml({0: "a"}, ("train", "val"), pose=False)


def test_flip_idx_is_an_involution_that_keeps_each_ring():
    assert sorted(FLIP_IDX) == list(range(9))
    assert [FLIP_IDX[i] for i in FLIP_IDX] == list(range(9))
    assert (
        set(FLIP_IDX[:4]) == {0, 1, 2, 3}
        and set(FLIP_IDX[4:8]) == {4, 5, 6, 7}
        and FLIP_IDX[8] == 8
    )


def test_reexport_removes_stale_labels_and_caches(tmp_path):
    root = tmp_path / "ds"
    prepare_root(root)
    (root / "labels" / "train").mkdir(parents=True)
    (root / "labels" / "train" / "old.txt").write_text("0 0.5 0.5 0.1 0.1\n")
    (root / "labels" / "train.cache").write_text("stale")
    (root / "labels" / "train" / "x.cache").write_text("stale")
    (root / "data.yaml").write_text("old")
    removed = prepare_root(root)
    assert not (root / "labels").exists() and not (root / "data.yaml").exists()
    assert "labels/" in removed and "data.yaml" in removed
    assert (root / MARKER).exists()


def test_refuses_a_folder_rig_did_not_write(tmp_path):
    (tmp_path / "thesis.tex").write_text("precious")
    with pytest.raises(DatasetError, match="not written by"):
        prepare_root(tmp_path)
    assert (tmp_path / "thesis.tex").read_text() == "precious"


def test_coco_keypoints(tmp_path):
    w = CocoWriter(tmp_path, {3: "soup-bowl"}, ("train", "val"))
    lb = label(image="images/train/s_000004.jpg", box=(10.0, 20.0, 110.0, 220.0))
    w.add(lb)
    w.finish()
    d = json.loads((tmp_path / "annotations" / "train.json").read_text())
    assert d["images"][0]["file_name"] == "images/train/s_000004.jpg"
    a = d["annotations"][0]
    # COCO boxes are continuous from the image's corner: our pixel-centre 10.0 is 10.5
    assert a["bbox"] == [10.5, 20.5, 100.0, 200.0] and a["area"] == 20000.0
    assert len(a["keypoints"]) == 27 and a["num_keypoints"] == 6
    assert a["keypoints"][0:3] == [0, 0, 0]
    cat = d["categories"][0]
    assert cat["id"] == a["category_id"] == 4 and len(cat["keypoints"]) == 9
    assert all(1 <= i <= 9 for e in cat["skeleton"] for i in e)
    assert json.loads((tmp_path / "annotations" / "val.json").read_text())["images"] == []
    # keypoints are pixel indices in COCO, as ours: unchanged
    assert a["keypoints"][3:6] == [110.0, 50.0, 2]
    assert len(cat["sigmas"]) == 9 and all(0 < x < 1 for x in cat["sigmas"])


def test_oks_sigmas_score_one_marker_radius_off_at_exp_minus_half(tmp_path):
    import math

    sig = oks_sigmas(200.0, 3.0)
    area = 200.0**2  # the box of a 200 px dish (1 px per mm)
    for i, r in ((1, 3.0), (0, 3.0 * math.sqrt(2))):  # an ordinary and an index marker
        e = r**2 / ((2 * sig[i]) ** 2 * area * 2)  # COCOeval's OKS exponent
        assert math.exp(-e) == pytest.approx(math.exp(-0.5), rel=1e-3)
    assert sig[0] == sig[4] > sig[1] == sig[8]
    # a class without a known dish gets the mean of the known ones
    w = CocoWriter(tmp_path, {0: "a", 1: "b", 2: "c"}, ("train",), {0: sig})
    assert w._sigmas(2) == sig
