import json

import pytest

from rig.annotate.export_coco import CocoWriter
from rig.annotate.export_yolo import MARKER, DatasetError, data_yaml, prepare_root, yaml_names
from rig.annotate.keypoints import FLIP_IDX
from rig.annotate.labels import Label, yolo_row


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
    lb = label(keypoints=[(320.0, 180.0, 2)], kp_conf=[1.0])
    cols = yolo_row(lb, pose=True).split()
    assert len(cols) == 32
    assert cols[-3:] == ["0.500000", "0.500000", "2"]
    assert cols[5:29] == ["0"] * 24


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
    assert a["bbox"] == [10.0, 20.0, 100.0, 200.0] and a["area"] == 20000.0
    assert len(a["keypoints"]) == 27 and a["num_keypoints"] == 6
    assert a["keypoints"][0:3] == [0, 0, 0]
    cat = d["categories"][0]
    assert cat["id"] == a["category_id"] == 4 and len(cat["keypoints"]) == 9
    assert all(1 <= i <= 9 for e in cat["skeleton"] for i in e)
    assert json.loads((tmp_path / "annotations" / "val.json").read_text())["images"] == []
