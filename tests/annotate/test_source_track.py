"""source.Track: the device-state window annotation interpolates in, against a plain
reference written from its definition (samples in time order, out-of-order ones
ignored, those older than keep_s behind the newest pruned, linear in between)."""

from __future__ import annotations

import bisect
import random

from rig.annotate.source import Track


class _Reference:
    def __init__(self, keep_s: float) -> None:
        self.keep_s = keep_s
        self.kept: list[tuple[float, float]] = []

    def add(self, ts: float, v: float) -> None:
        if self.kept and ts < self.kept[-1][0]:
            return
        self.kept.append((ts, v))
        self.kept = [(a, b) for a, b in self.kept if a >= ts - self.keep_s]

    def at(self, t: float) -> float | None:
        kept = self.kept
        if not kept:
            return None
        i = bisect.bisect_left([a for a, _ in kept], t)
        if i == 0:
            return kept[0][1]
        if i >= len(kept):
            return kept[-1][1]
        (t0, v0), (t1, v1) = kept[i - 1], kept[i]
        a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        return v0 + a * (v1 - v0)


def test_track_interpolates_and_prunes_as_its_definition_says():
    rng = random.Random(3)
    tr = Track(keep_s=2.0)
    assert tr.at(0.0) is None and not tr
    ref = _Reference(2.0)
    compacted, prev_lo = False, 0
    t = 0.0
    for k in range(5000):  # past the list compaction (every >1024 pruned samples)
        t += rng.choice((0.004, 0.01, 0.0, -0.003))  # repeats and out-of-order ones too
        v = rng.uniform(-5, 5)
        ref.add(t, v)
        tr.add(t, v)
        compacted = compacted or tr._lo < prev_lo
        prev_lo = tr._lo
        if k % 97 == 0:
            for q in (t - 2.5, t - 1.0, t - 0.003, t, t + 1.0):
                got = tr.at(q)
                assert got is not None
                assert got[0] == ref.at(q)
    assert tr and compacted
