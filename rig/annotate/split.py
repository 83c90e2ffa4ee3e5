"""Train/val/test split that keeps near-identical pairs on one side.

``time`` (default): the session is cut into blocks of ``block_s`` seconds; in
every run of G consecutive blocks a seeded permutation hands out exactly the
requested proportion of blocks to each split, so every part of the session
feeds every split and a dish seen in one place in one block never straddles
train and val. When the session's length is known (`for_duration`), blocks are
shortened so that it has at least ``min_blocks`` of them, and the runs tile the
session evenly (no run is cut short by its end, which would hand out a random
part of a permutation: 66/28/6 % for 0.8/0.1/0.1 on 20 s with 2 s blocks).
``cell``: the platform is cut into square cells (the dish's
diameter by default) and each cell goes to one split by a seeded hash, so a
place revisited later stays on the same side.

Both are pure functions of (seed, session name, time or position), so they are
reproducible and streaming-friendly.
"""

from __future__ import annotations

import hashlib
import math
import random
from dataclasses import dataclass, replace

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
    return tuple(p / s for p in parts)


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
    blocks: int = 0  # blocks in the session when its length is known, else 0
    min_blocks: int = 20
    min_block_s: float = 0.5

    def names(self) -> tuple[str, ...]:
        return SPLITS[: len(self.ratios)]

    def for_duration(self, duration_s: float | None) -> Splitter:
        """This splitter for a session of this length (None: unknown, e.g. truncated)."""
        if not duration_s or duration_s <= 0:
            return self
        block = max(self.min_block_s, min(self.block_s, duration_s / self.min_blocks))
        return replace(self, block_s=block, blocks=max(1, math.ceil(duration_s / block - 1e-9)))

    def _group_of(self, b: int) -> tuple[int, int, int]:
        """(group index, position in it, group size) of block b."""
        if self.blocks <= 0 or b >= self.blocks:
            g, pos = divmod(b, self.group)
            return g, pos, self.group
        n = math.ceil(self.blocks / self.group)  # groups tiling the session, sizes within 1
        base, extra = divmod(self.blocks, n)
        big = extra * (base + 1)
        if b < big:
            g, pos = divmod(b, base + 1)
            return g, pos, base + 1
        g, pos = divmod(b - big, base)
        return extra + g, pos, base

    def block(self, session: str, t_rel: float) -> str:
        b = int(math.floor(max(0.0, t_rel) / self.block_s))
        g, pos, size = self._group_of(b)
        q = _quota(self.ratios, size)
        seq = [i for i, n in enumerate(q) for _ in range(n)]
        random.Random(_h(self.seed, session, g, size)).shuffle(seq)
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


def achieved(counts: dict[str, int], ratios: tuple[float, ...], tol: float = 0.05) -> str | None:
    """A warning when the split achieved is more than tol from the one requested."""
    total = sum(counts.values())
    if total == 0:
        return None
    got = [counts.get(name, 0) / total for name in SPLITS[: len(ratios)]]
    if all(abs(g - r) <= tol + 1e-9 for g, r in zip(got, ratios, strict=True)):
        return None
    pct = "/".join(f"{100 * g:.0f}" for g in got)
    want = "/".join(f"{100 * r:.0f}" for r in ratios)
    return (
        f"split achieved {pct} % of {total} images ({', '.join(SPLITS[: len(ratios)])}), "
        f"requested {want} %: the session is short or its kept pairs bunch in time"
    )


SLACK = 0.25  # blocks: how far behind the neediest split the seeded choice may be


class Balancer:
    """Holds the split of a stream of labels to the requested fractions.

    A block keeps the Splitter's seeded choice when that split is owed labels (its
    share of the labels so far and of this block, minus what it holds) within
    SLACK blocks of the split owed most; else it goes to the split owed most. Kept
    labels bunch in time (dedup drops still periods, hidden ink whole seconds), so
    block counts alone can miss the fractions; this bounds the miss by about one
    block's labels. Reproducible: a function of the seed and the labels in order."""

    def __init__(self, splitter: Splitter) -> None:
        self.splitter = splitter
        self.counts = {name: 0 for name in splitter.names()}
        self._blocks: dict[tuple[str, int], str] = {}

    def assign(
        self,
        session: str,
        t_rel: float,
        platform_mm: tuple[float, float] | None,
        splitter: Splitter | None = None,
    ) -> str:
        """The split of a label; `splitter` is the session's (`Splitter.for_duration`)."""
        sp = splitter or self.splitter
        if sp.by == "cell" and platform_mm is not None:
            name = sp.cell(*platform_mm)
        else:
            key = (session, int(math.floor(max(0.0, t_rel) / sp.block_s)))
            name = self._blocks.get(key) or self._decide(key, sp.block(session, t_rel))
        self.counts[name] = self.counts.get(name, 0) + 1
        return name

    def _decide(self, key: tuple[str, int], proposed: str) -> str:
        ratios = dict(zip(SPLITS, self.splitter.ratios, strict=False))
        n = sum(self.counts.values())
        m = n / len(self._blocks) if self._blocks else 1.0  # labels per block so far
        owed = {s: ratios[s] * (n + m) - self.counts[s] for s in ratios}  # after this block
        top = max(owed.values())
        name = proposed if owed[proposed] >= top - SLACK * m else max(owed, key=owed.__getitem__)
        self._blocks[key] = name
        return name
