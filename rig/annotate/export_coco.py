"""COCO keypoints JSON, one file per split: DIR/annotations/{split}.json.

file_name is relative to the dataset root (images/train/x.jpg). Pixel
conventions are COCO's own: bbox [x, y, w, h] in continuous coordinates whose
origin is the image's top-left corner (so our pixel-centre x becomes x + 0.5),
keypoints 9 x (x, y, v) as pixel indices (pixel centres at integers, as ours:
unchanged), v=0 with 0, 0 for keypoints not seen. Categories carry keypoint
names, a 1-based skeleton and `sigmas`, the per-keypoint OKS constants that
COCOeval needs for anything but COCO's 17 person keypoints.

Streamed: each image and annotation entry is written as JSON to an unnamed
temporary file as its label comes, and the files are assembled at the end, so
memory does not grow with the dataset (the bytes are those of one json.dumps).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

from rig.annotate.keypoints import K_NINE, KEYPOINT_NAMES, SKELETON
from rig.annotate.labels import Label

INDEX_KEYPOINTS = (0, 4)  # index markers: twice the area of the others


def oks_sigmas(diameter_mm: float, marker_radius_mm: float) -> list[float]:
    """Per-keypoint OKS sigmas: a keypoint one marker radius off scores exp(-1/2).

    COCOeval scores a keypoint exp(-d^2 / (2 area (2 sigma)^2)) with `area` the
    annotation's (our box, about the dish diameter squared), so sigma = r / (2 D)
    with r the marker's radius (sqrt(2) r for the index markers)."""
    d = max(diameter_mm, 1e-6)
    return [
        round((marker_radius_mm * (2**0.5 if i in INDEX_KEYPOINTS else 1.0)) / (2 * d), 5)
        for i in range(K_NINE)
    ]


class CocoWriter:
    def __init__(
        self,
        root: Path,
        names: dict[int, str],
        splits: tuple[str, ...],
        sigmas: Mapping[int, Sequence[float]] | None = None,
    ) -> None:
        self.root = root
        self.names = names
        self.splits = splits
        self.sigmas = dict(sigmas or {})
        self.images = {s: _JsonList(root) for s in splits}
        self.anns = {s: _JsonList(root) for s in splits}

    def add(self, lb: Label) -> None:
        s = lb.split
        img_id = len(self.images[s]) + 1
        self.images[s].append(
            {
                "id": img_id,
                "file_name": lb.image,
                "width": lb.width,
                "height": lb.height,
                "rig_session": lb.session,
                "rig_white_seq": lb.white_seq,
                "rig_uv_seq": lb.uv_seq,
            }
        )
        x0, y0, x1, y1 = (float(v) for v in lb.box)
        kps = list(lb.keypoints)
        if len(kps) < K_NINE:
            kps = [(0.0, 0.0, 0)] * (K_NINE - len(kps)) + kps
        flat: list[float] = []
        for x, y, v in kps[-K_NINE:]:
            flat += [round(x, 2), round(y, 2), int(v)] if v > 0 else [0, 0, 0]
        self.anns[s].append(
            {
                "id": len(self.anns[s]) + 1,
                "image_id": img_id,
                "category_id": lb.class_id + 1,  # COCO ids start at 1
                "bbox": [
                    round(x0 + 0.5, 2),
                    round(y0 + 0.5, 2),
                    round(x1 - x0, 2),
                    round(y1 - y0, 2),
                ],
                "area": round((x1 - x0) * (y1 - y0), 2),
                "iscrowd": 0,
                "keypoints": flat,
                "num_keypoints": sum(1 for k in kps if k[2] > 0),
            }
        )

    def _sigmas(self, cid: int) -> list[float]:
        if cid in self.sigmas:
            return list(self.sigmas[cid])
        known = list(self.sigmas.values())
        if not known:  # no dish size known: a 3 mm marker on a 150 mm dish
            return oks_sigmas(150.0, 3.0)
        return [round(sum(col) / len(col), 5) for col in zip(*known, strict=True)]

    def finish(self) -> list[str]:
        out = []
        cats = [
            {
                "id": cid + 1,
                "name": name,
                "supercategory": "dish",
                "keypoints": KEYPOINT_NAMES,
                "skeleton": SKELETON,
                "sigmas": self._sigmas(cid),
            }
            for cid, name in sorted(self.names.items())
        ]
        d = self.root / "annotations"
        d.mkdir(parents=True, exist_ok=True)
        for s in self.splits:
            p = d / f"{s}.json"
            # the bytes of json.dumps({"info", "images", "annotations", "categories"})
            info = {"description": "written by rig annotate", "version": "1"}
            with p.open("w") as fh:
                fh.write(f'{{"info": {json.dumps(info)}, "images": ')
                self.images[s].copy_to(fh)
                fh.write(', "annotations": ')
                self.anns[s].copy_to(fh)
                fh.write(f', "categories": {json.dumps(cats)}}}')
            out.append(str(p.relative_to(self.root)))
        self.close()
        return out

    def close(self) -> None:
        for parts in (self.images, self.anns):
            for jl in parts.values():
                jl.close()


class _JsonList:
    """A JSON array written entry by entry to an unnamed temporary file."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.n = 0
        self._f: IO[str] | None = None

    def __len__(self) -> int:
        return self.n

    def append(self, item: object) -> None:
        if self._f is None:
            # closed in close() (finish calls it); unnamed, so a crash leaves nothing behind
            self._f = tempfile.TemporaryFile(  # noqa: SIM115
                "w+", dir=self.root if self.root.is_dir() else None
            )
        self._f.write((", " if self.n else "") + json.dumps(item))
        self.n += 1

    def copy_to(self, fh: IO[str]) -> None:
        fh.write("[")
        if self._f is not None:
            self._f.seek(0)
            shutil.copyfileobj(self._f, fh)
        fh.write("]")

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
