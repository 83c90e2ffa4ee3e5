"""Train/val/test split that keeps near-identical pairs on one side.

``time`` (default): the session is cut into blocks of ``block_s`` seconds; in
every run of G consecutive blocks a seeded permutation hands out exactly the
requested proportion of blocks to each split, so every part of the session
feeds every split and a dish seen in one place in one block never straddles
train and val. ``cell``: the platform is cut into square cells (the dish's
diameter by default) and each cell goes to one split by a seeded hash, so a
place revisited later stays on the same side.

Both are pure functions of (seed, session name, time or position), so they are
reproducible and streaming-friendly.
"""

from __future__ import annotations

import hashlib
import math
import random
from dataclasses import dataclass

SPLITS = ("train", "val", "test")


def parse_ratios(text: str) -> tuple[float, ...]:
    try:
        parts = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--split {text!r}: expected numbers like 0.8,0.1,0.1") from None
    if not 1 <= len(parts) <= 3 or any(p < 0 for p in parts) or sum(parts) <= 0:
        raise ValueError(
            f"--split {text!r}: expected 1 to 3 non-negative fractions (train,val[,test])"
        )
    s = sum(parts)
    out = tuple(p / s for p in parts)
    if len(out) >= 2 and out[1] == 0 and len(out) == 2:
        pass
    return out


def _quota(ratios: tuple[float, ...], group: int) -> list[int]:
    """Largest-remainder apportionment of `group` blocks."""
    raw = [r * group for r in ratios]
    base = [int(math.floor(x)) for x in raw]
    left = group - sum(base)
    order = sorted(range(len(ratios)), key=lambda i: -(raw[i] - base[i]))
    for i in order[:left]:
        base[i] += 1
    return base


def _h(*parts: object) -> int:
    return int.from_bytes(hashlib.sha256("|".join(map(str, parts)).encode()).digest()[:8], "big")


@dataclass(frozen=True)
class Splitter:
    ratios: tuple[float, ...] = (0.8, 0.1, 0.1)
    seed: int = 0
    by: str = "time"  # time | cell
    block_s: float = 2.0
    cell_mm: float = 100.0
    group: int = 20

    def names(self) -> tuple[str, ...]:
        return SPLITS[: len(self.ratios)]

    def block(self, session: str, t_rel: float) -> str:
        b = int(math.floor(max(0.0, t_rel) / self.block_s))
        g, pos = divmod(b, self.group)
        q = _quota(self.ratios, self.group)
        seq = [i for i, n in enumerate(q) for _ in range(n)]
        random.Random(_h(self.seed, session, g)).shuffle(seq)
        return SPLITS[seq[pos]]

    def cell(self, x_mm: float, y_mm: float) -> str:
        ix, iy = int(math.floor(x_mm / self.cell_mm)), int(math.floor(y_mm / self.cell_mm))
        u = (_h(self.seed, "cell", ix, iy) % 1_000_000) / 1_000_000
        acc = 0.0
        for name, r in zip(SPLITS, self.ratios, strict=False):
            acc += r
            if u < acc:
                return name
        return SPLITS[len(self.ratios) - 1]

    def assign(self, session: str, t_rel: float, platform_mm: tuple[float, float] | None) -> str:
        if self.by == "cell" and platform_mm is not None:
            return self.cell(*platform_mm)
        return self.block(session, t_rel)
