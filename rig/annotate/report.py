"""Look at the result: contact sheet of sampled pairs, coverage heatmap, summary JSON."""

from __future__ import annotations

import base64
import json
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rig.annotate.labels import Label

KP_COLOURS = [
    (0, 0, 255),
    (0, 128, 255),
    (0, 255, 255),
    (0, 255, 0),
    (255, 0, 255),
    (255, 0, 128),
    (255, 128, 0),
    (255, 255, 0),
    (0, 0, 255),
]


@dataclass
class Sample:
    label: Label
    white_b64: bytes | str
    uv_b64: bytes | str | None


class Reservoir:
    """A seeded, fixed-size uniform sample of a stream (Algorithm R)."""

    def __init__(self, size: int, seed: int) -> None:
        self.size = size
        self.rng = random.Random(seed)
        self.items: list[Sample] = []
        self.seen = 0

    def offer(self, make: Any) -> None:
        self.seen += 1
        if len(self.items) < self.size:
            self.items.append(make())
        else:
            j = self.rng.randrange(self.seen)
            if j < self.size:
                self.items[j] = make()


def _decode_small(b64: bytes | str, target_w: int) -> tuple[np.ndarray, float]:
    data = np.frombuffer(base64.b64decode(b64), np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:
        img = np.zeros((target_w * 9 // 16, target_w, 3), np.uint8)
        return img, 1.0
    s = target_w / img.shape[1]
    return cv2.resize(
        img, (target_w, max(1, int(round(img.shape[0] * s)))), interpolation=cv2.INTER_AREA
    ), s


def draw_label(img: np.ndarray, lb: Label, s: float) -> None:
    x0, y0, x1, y1 = (int(round(v * s)) for v in lb.box)
    cv2.rectangle(
        img, (x0, y0), (x1 - 1, y1 - 1), (0, 255, 0) if lb.box_mode == "tight" else (0, 200, 255), 1
    )
    for i, (x, y, v) in enumerate(lb.keypoints):
        if v <= 0:
            continue
        c = KP_COLOURS[i % len(KP_COLOURS)] if len(lb.keypoints) > 1 else (0, 0, 255)
        p = (int(round(x * s)), int(round(y * s)))
        cv2.circle(img, p, 3, c, 1, cv2.LINE_AA)
        if len(lb.keypoints) > 1 and i < len(lb.keypoints) - 1:
            cv2.putText(
                img, str(i), (p[0] + 3, p[1] - 3), cv2.FONT_HERSHEY_PLAIN, 0.8, c, 1, cv2.LINE_AA
            )
    if lb.grasp is not None:
        gx, gy = int(round(lb.grasp[0] * s)), int(round(lb.grasp[1] * s))
        cv2.drawMarker(img, (gx, gy), (0, 0, 255), cv2.MARKER_CROSS, 9, 1)


def contact_sheet(samples: list[Sample], path: Path, tile_w: int = 320, cols: int = 3) -> bool:
    if not samples:
        return False
    tiles = []
    for sm in sorted(samples, key=lambda x: (x.label.session, x.label.white_seq)):
        w, s = _decode_small(sm.white_b64, tile_w)
        draw_label(w, sm.label, s)
        if sm.uv_b64:
            u, su = _decode_small(sm.uv_b64, tile_w)
            draw_label(u, sm.label, su)
            if u.shape != w.shape:
                u = cv2.resize(u, (w.shape[1], w.shape[0]))
            tile = np.hstack([w, u])
        else:
            tile = w
        cap = np.zeros((16, tile.shape[1], 3), np.uint8)
        lb = sm.label
        cv2.putText(
            cap,
            f"{lb.session} w{lb.white_seq}/uv{lb.uv_seq} {lb.split} {lb.box_mode} {lb.interp}",
            (3, 12),
            cv2.FONT_HERSHEY_PLAIN,
            0.9,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        tiles.append(np.vstack([cap, tile]))
    th = max(t.shape[0] for t in tiles)
    tw = max(t.shape[1] for t in tiles)
    tiles = [
        cv2.copyMakeBorder(t, 0, th - t.shape[0] + 4, 0, tw - t.shape[1] + 4, cv2.BORDER_CONSTANT)
        for t in tiles
    ]
    cols = min(cols, len(tiles)) if tiles[0].shape[1] < 500 else min(2, len(tiles))
    rows = [
        np.hstack(
            tiles[i : i + cols] + [np.zeros_like(tiles[0])] * (cols - len(tiles[i : i + cols]))
        )
        for i in range(0, len(tiles), cols)
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    return bool(cv2.imwrite(str(path), np.vstack(rows)))


class Coverage:
    """Grasp points over the field of view: a histogram and the fraction of cells visited."""

    def __init__(self, width: int, height: int, cells_x: int = 16) -> None:
        self.width, self.height = width, height
        self.cx = cells_x
        self.cy = max(1, int(round(cells_x * height / width)))
        self.fine = np.zeros((self.cy * 4, self.cx * 4), np.int64)

    def add(self, x: float, y: float) -> None:
        i = min(self.fine.shape[1] - 1, max(0, int(x / self.width * self.fine.shape[1])))
        j = min(self.fine.shape[0] - 1, max(0, int(y / self.height * self.fine.shape[0])))
        self.fine[j, i] += 1

    def fraction(self) -> float:
        coarse = self.fine.reshape(self.cy, 4, self.cx, 4).sum(axis=(1, 3))
        return float((coarse > 0).mean())

    def heatmap(self, path: Path, out_w: int = 640) -> bool:
        h = np.log1p(self.fine.astype(np.float64))
        if h.max() > 0:
            h = h / h.max()
        img = cv2.applyColorMap((h * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
        out_h = int(round(out_w * self.height / self.width))
        img = cv2.resize(img, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
        for i in range(1, self.cx):
            x = int(i * out_w / self.cx)
            cv2.line(img, (x, 0), (x, out_h - 1), (70, 70, 70), 1)
        for j in range(1, self.cy):
            y = int(j * out_h / self.cy)
            cv2.line(img, (0, y), (out_w - 1, y), (70, 70, 70), 1)
        n = int(self.fine.sum())
        cv2.putText(
            img,
            f"{n} grasp points, {100 * self.fraction():.0f}% of {self.cx}x{self.cy} cells",
            (6, out_h - 8),
            cv2.FONT_HERSHEY_PLAIN,
            1.0,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        return bool(cv2.imwrite(str(path), img))


def write_json(path: Path, data: dict[str, Any]) -> None:
    def default(o: Any) -> Any:
        if isinstance(o, np.integer):
            return int(o)
        if isinstance(o, np.floating):
            return float(o) if math.isfinite(float(o)) else None
        if isinstance(o, Path):
            return str(o)
        raise TypeError(type(o).__name__)

    path.write_text(json.dumps(data, indent=2, default=default) + "\n")
