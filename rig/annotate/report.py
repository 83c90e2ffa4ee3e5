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
from rig.coverage import CoverageCount, CoverageSpec, Figures
from rig.coverage import Sample as CoverageSample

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


_REDUCED = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4))


def _decode_small(
    b64: bytes | str, target_w: int, full_w: int | None = None
) -> tuple[np.ndarray, float]:
    """The image as a tile target_w wide, and the tile's pixels per full-image pixel.
    With the full width known, decoded DCT-scaled by the largest factor that keeps it
    at least that wide (a 720p frame at 1/4 costs about a third of a full decode, and
    the sheet holds a few dozen), then resized."""
    data = np.frombuffer(base64.b64decode(b64), np.uint8)
    flag = next((f for k, f in _REDUCED if full_w and full_w // k >= target_w), cv2.IMREAD_COLOR)
    img = cv2.imdecode(data, flag)
    if img is None:
        img = np.zeros((target_w * 9 // 16, target_w, 3), np.uint8)
        return img, 1.0
    s = target_w / (full_w or img.shape[1])
    th = max(1, int(round(img.shape[0] * target_w / img.shape[1])))
    return cv2.resize(img, (target_w, th), interpolation=cv2.INTER_AREA), s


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
        w, s = _decode_small(sm.white_b64, tile_w, sm.label.width)
        draw_label(w, sm.label, s)
        if sm.uv_b64:
            u, su = _decode_small(sm.uv_b64, tile_w, sm.label.width)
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
    """Kept pairs in the bins of rig.coverage (the session's `rig.coverage` spec), and
    a field-of-view heatmap per camera-height band."""

    def __init__(self, spec: CoverageSpec, note: str | None = None) -> None:
        self.spec = spec
        self.note = note
        self.count = CoverageCount(spec)

    def add(self, grasp: tuple[float, float], camera_height_mm: float | None, tilt: float) -> None:
        h = camera_height_mm if camera_height_mm is not None else self.spec.height_edges_mm[0]
        self.count.add(CoverageSample(grasp[0], grasp[1], h, tilt))

    def figures(self) -> Figures:
        return self.count.figures()

    def heatmap(self, path: Path, tile_w: int = 400) -> bool:
        """One tile per camera-height band: kept pairs per field-of-view cell (all tilt
        bins), unreachable cells hatched grey, full cells (>= k in every tilt bin)
        outlined green, with the band's dataset coverage written under it."""
        spec, c = self.spec, self.count
        per_cell = c.counts.sum(axis=1)  # (bands, rows, cols)
        full = (c.need().sum(axis=1) == 0) & c.mask
        top = max(1, int(per_cell.max()))
        tile_h = int(round(tile_w * spec.height / spec.width))
        cw, chh = tile_w / spec.cells_x, tile_h / spec.cells_y
        tiles = []
        for b in range(spec.bands):
            lvl = np.log1p(per_cell[b].astype(np.float64)) / math.log1p(top)
            img = cv2.applyColorMap((lvl * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
            img = cv2.resize(img, (tile_w, tile_h), interpolation=cv2.INTER_NEAREST)
            for r in range(spec.cells_y):
                for col in range(spec.cells_x):
                    p0 = (int(col * cw), int(r * chh))
                    p1 = (int((col + 1) * cw) - 1, int((r + 1) * chh) - 1)
                    if not c.mask[b, r, col]:
                        cv2.rectangle(img, p0, p1, (90, 90, 90), -1)
                    elif full[b, r, col]:
                        cv2.rectangle(img, p0, p1, (0, 200, 0), 2)
                    else:
                        cv2.rectangle(img, p0, p1, (70, 70, 70), 1)
            bins = int(c.mask[b].sum()) * spec.tilts
            nfull = int(((c.counts[b] >= spec.k) & c.mask[b][None]).sum())
            lo, hi = spec.height_edges_mm[b], spec.height_edges_mm[b + 1]
            text = f"camera {lo:.0f}-{hi:.0f} mm: {nfull}/{bins} bins >= {spec.k}"
            foot = np.zeros((22, tile_w, 3), np.uint8)
            cv2.putText(
                foot, text, (4, 16), cv2.FONT_HERSHEY_PLAIN, 1.0, (255, 255, 255), 1, cv2.LINE_AA
            )
            tile = np.vstack([img, foot])
            tiles.append(cv2.copyMakeBorder(tile, 2, 2, 2, 2, cv2.BORDER_CONSTANT))
        path.parent.mkdir(parents=True, exist_ok=True)
        return bool(cv2.imwrite(str(path), np.hstack(tiles)))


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
