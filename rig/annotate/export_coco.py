"""COCO keypoints JSON, one file per split: DIR/annotations/{split}.json.

file_name is relative to the dataset root (images/train/x.jpg); bbox is
[x, y, w, h] in pixels; keypoints are 9 x (x, y, v) in pixels, v=0 with 0, 0
for keypoints not seen; categories carry keypoint names and a 1-based skeleton.
"""

from __future__ import annotations

import json
from pathlib import Path

from rig.annotate.keypoints import K_NINE, KEYPOINT_NAMES, SKELETON
from rig.annotate.labels import Label


class CocoWriter:
    def __init__(self, root: Path, names: dict[int, str], splits: tuple[str, ...]) -> None:
        self.root = root
        self.names = names
        self.splits = splits
        self.images: dict[str, list[dict[str, object]]] = {s: [] for s in splits}
        self.anns: dict[str, list[dict[str, object]]] = {s: [] for s in splits}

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
                "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                "area": round((x1 - x0) * (y1 - y0), 2),
                "iscrowd": 0,
                "keypoints": flat,
                "num_keypoints": sum(1 for k in kps if k[2] > 0),
            }
        )

    def finish(self) -> list[str]:
        out = []
        cats = [
            {
                "id": cid + 1,
                "name": name,
                "supercategory": "dish",
                "keypoints": KEYPOINT_NAMES,
                "skeleton": SKELETON,
            }
            for cid, name in sorted(self.names.items())
        ]
        d = self.root / "annotations"
        d.mkdir(parents=True, exist_ok=True)
        for s in self.splits:
            p = d / f"{s}.json"
            p.write_text(
                json.dumps(
                    {
                        "info": {"description": "written by rig annotate", "version": "1"},
                        "images": self.images[s],
                        "annotations": self.anns[s],
                        "categories": cats,
                    }
                )
            )
            out.append(str(p.relative_to(self.root)))
        return out
