"""Ultralytics YOLO dataset (detect or pose), the manifest, and the dataset folder.

Layout: DIR/images/{train,val,test}/NAME.jpg, DIR/labels/{split}/NAME.txt,
DIR/data.yaml (no ``path:`` key: a relative path would be resolved against the
current directory; without it the yaml's folder is the root). Images are the
white frames' JPEG bytes as recorded, never re-encoded.

Re-exporting into the same folder first removes what a previous export wrote
(images, labels, the loader's ``labels/*.cache``), so no stale label or cache
survives. A folder that is not empty and was not written by rig is refused.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

from rig.annotate.keypoints import FLIP_IDX, K_NINE, KEYPOINT_NAMES
from rig.annotate.labels import Label

MARKER = ".rig-dataset"
MANAGED = (
    "images",
    "labels",
    "annotations",
    "report",
    "manifest.csv",
    "dropped.csv",
    "summary.json",
    "data.yaml",
)


class DatasetError(RuntimeError):
    pass


def prepare_root(root: Path) -> list[str]:
    """Make root ready for a fresh export; returns what was removed."""
    removed: list[str] = []
    if root.exists() and not root.is_dir():
        raise DatasetError(f"{root} exists and is not a directory")
    if root.exists() and any(root.iterdir()) and not (root / MARKER).exists():
        raise DatasetError(
            f"{root} is not empty and was not written by `rig annotate`; choose a new or empty "
            "folder"
        )
    root.mkdir(parents=True, exist_ok=True)
    for name in MANAGED:
        p = root / name
        if p.is_dir():
            shutil.rmtree(p)
            removed.append(name + "/")
        elif p.exists():
            p.unlink()
            removed.append(name)
    for cache in root.rglob("*.cache"):  # anything the YOLO loader left behind
        cache.unlink()
        removed.append(str(cache.relative_to(root)))
    (root / MARKER).write_text(
        "written by rig annotate; its managed files are replaced on re-export\n"
    )
    return removed


def yaml_names(names: dict[int, str]) -> dict[int, str]:
    """YOLO needs a name for every index up to the largest class id."""
    if not names:
        return {0: "dish"}
    top = max(names)
    return {i: names.get(i, f"class{i}") for i in range(top + 1)}


def _q(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid YAML scalar


def data_yaml(names: dict[int, str], splits: tuple[str, ...], pose: bool) -> str:
    lines = [
        "# written by rig annotate; paths are relative to this file's folder (no `path:` on "
        "purpose)"
    ]
    for s in ("train", "val", "test"):
        if s in splits:
            lines.append(f"{s}: images/{s}")
    lines.append("names:")
    for i, n in yaml_names(names).items():
        lines.append(f"  {i}: {_q(n)}")
    if pose:
        lines.append(f"kpt_shape: [{K_NINE}, 3]")
        lines.append(f"flip_idx: [{', '.join(str(i) for i in FLIP_IDX)}]")
        lines.append("# keypoints: " + ", ".join(f"{i} {n}" for i, n in enumerate(KEYPOINT_NAMES)))
    return "\n".join(lines) + "\n"


def clip01(v: float) -> float:
    return 0.0 if v < 0 else 1.0 if v > 1 else v


def yolo_row(label: Label, pose: bool, k: int = 9) -> str:
    """`class cx cy w h` (+ k x `x y v` for pose), normalised and clipped to [0, 1].

    YOLO's normalised coordinates run from the image's left (top) edge, 0, to its
    right (bottom) edge, 1; ours put pixel centres at integers, so a coordinate x
    becomes (x + 0.5) / W, for box edges and keypoints alike."""
    W, H = float(label.width), float(label.height)
    x0, y0, x1, y1 = label.box
    x0, x1 = clip01((x0 + 0.5) / W), clip01((x1 + 0.5) / W)
    y0, y1 = clip01((y0 + 0.5) / H), clip01((y1 + 0.5) / H)
    vals = [
        f"{label.class_id}",
        f"{(x0 + x1) / 2:.6f}",
        f"{(y0 + y1) / 2:.6f}",
        f"{x1 - x0:.6f}",
        f"{y1 - y0:.6f}",
    ]
    if pose:
        kps = list(label.keypoints)
        if len(kps) < k:  # a one-marker layout: its grasp point is the last keypoint
            kps = [(0.0, 0.0, 0)] * (k - len(kps)) + kps
        for x, y, v in kps[-k:]:
            if v <= 0:
                vals += ["0", "0", "0"]
            else:
                vals += [
                    f"{clip01((x + 0.5) / W):.6f}",
                    f"{clip01((y + 0.5) / H):.6f}",
                    str(int(v)),
                ]
    return " ".join(vals)


class YoloWriter:
    def __init__(
        self, root: Path, names: dict[int, str], splits: tuple[str, ...], pose: bool
    ) -> None:
        self.root = root
        self.names = names
        self.splits = splits
        self.pose = pose
        self.counts = {s: 0 for s in splits}
        for s in splits:
            (root / "images" / s).mkdir(parents=True, exist_ok=True)
            (root / "labels" / s).mkdir(parents=True, exist_ok=True)

    def write(self, label: Label, jpeg: bytes) -> str:
        rel = f"images/{label.split}/{label.stem()}.jpg"
        (self.root / rel).write_bytes(jpeg)
        (self.root / "labels" / label.split / f"{label.stem()}.txt").write_text(
            yolo_row(label, self.pose) + "\n"
        )
        self.counts[label.split] = self.counts.get(label.split, 0) + 1
        return rel

    def finish(self) -> None:
        (self.root / "data.yaml").write_text(data_yaml(self.names, self.splits, self.pose))


MANIFEST_FIELDS = [
    "image",
    "session",
    "white_seq",
    "uv_seq",
    "class",
    "class_name",
    "split",
    "grasp_x",
    "grasp_y",
    "grasp_conf",
    "box_x0",
    "box_y0",
    "box_x1",
    "box_y1",
    "box_mode",
    "keypoints_visible",
    "camera_height_mm",
    "tilt_deg",
    "tilt_dir_deg",
    "t",
    "interp",
    "keep_reason",
]


def _fmt(v: object) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


class ManifestWriter:
    """manifest.csv (one row per image) and dropped.csv (one row per dropped pair)."""

    def __init__(self, root: Path) -> None:
        self._f = (root / "manifest.csv").open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(MANIFEST_FIELDS)
        self._df = (root / "dropped.csv").open("w", newline="")
        self._dw = csv.writer(self._df)
        self._dw.writerow(["session", "white_seq", "uv_seq", "reason", "duplicate_of", "detail"])

    def row(self, lb: Label) -> None:
        g = lb.grasp
        self._w.writerow(
            [
                lb.image,
                lb.session,
                lb.white_seq,
                lb.uv_seq,
                lb.class_id,
                lb.class_name,
                lb.split,
                _fmt(g[0] if g else None),
                _fmt(g[1] if g else None),
                _fmt(lb.grasp_conf),
                *(_fmt(float(v)) for v in lb.box),
                lb.box_mode,
                sum(1 for k in lb.keypoints if k[2] > 0),
                _fmt(lb.camera_height_mm),
                _fmt(lb.tilt_deg),
                _fmt(lb.tilt_dir_deg),
                _fmt(lb.t),
                lb.interp,
                lb.keep_reason,
            ]
        )

    def dropped(
        self,
        session: str,
        white_seq: int | None,
        uv_seq: int | None,
        reason: str,
        dup: str | None,
        detail: str,
    ) -> None:
        self._dw.writerow(
            [
                session,
                "" if white_seq is None else white_seq,
                "" if uv_seq is None else uv_seq,
                reason,
                dup or "",
                detail,
            ]
        )

    def close(self) -> None:
        self._f.close()
        self._df.close()
