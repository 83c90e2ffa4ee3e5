"""Pairs in flight, finalised in frame order.

A pair is finalised once its own detection is done and so are the UV frames
around its white frame (up to 3 before and 5 after), which motion compensation
may read. The UV keypoints of finalised pairs are remembered for a while for the
same reason.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future
from typing import Any

from rig.annotate.dispatch import InFlight
from rig.annotate.keypoints import Keypoints
from rig.annotate.pairing import LightModel, classify_rows

BEHIND, AHEAD = 3, 5  # UV frames around a white frame that its label may read
KEEP_SEQS = 64  # how long a finalised UV frame's keypoints are remembered


class PairWindow:
    def __init__(self, light: LightModel) -> None:
        self.light = light
        self._q: deque[InFlight] = deque()
        self._uv: dict[int, tuple[float, Keypoints]] = {}
        self._white: dict[int, tuple[float, tuple[float, float]]] = {}

    def __len__(self) -> int:
        return len(self._q)

    def add(self, p: InFlight) -> None:
        self._q.append(p)

    def pop_ready(self, last_pushed: int, final: bool = False) -> InFlight | None:
        """The oldest pair if it can be finalised now."""
        if not self._q or not self._q[0].done():
            return None
        if final:
            ok = all(q.done() for q in self._q)
        else:
            w = self._q[0].pair.white.seq
            ok = last_pushed > w + AHEAD and all(
                q.done() for q in self._q if w - BEHIND <= q.pair.uv.seq <= w + AHEAD
            )
        return self._q.popleft() if ok else None

    def remember(self, uv_seq: int, t: float, kp: Keypoints) -> None:
        """A finalised pair's UV keypoints (its UV frame passed the light check)."""
        self._uv[uv_seq] = (t, kp)

    def remember_white(self, white_seq: int, t: float, centre: tuple[float, float]) -> None:
        """A finalised pair's dish centre in its white frame (which passed the light check)."""
        self._white[white_seq] = (t, centre)

    def prune(self, last_pushed: int) -> None:
        for s in [s for s in self._uv if s < last_pushed - KEEP_SEQS]:
            del self._uv[s]
        for s in [s for s in self._white if s < last_pushed - KEEP_SEQS]:
            del self._white[s]

    def dish_centre(self, seq: int) -> tuple[float, tuple[float, float]] | None:
        """(time, dish centre) in white frame seq, finalised or done ahead, if it is clean white."""
        if seq in self._white:
            return self._white[seq]
        for q in self._q:
            if q.pair.white.seq == seq and q.done():
                d = q.detection()
                c = d.dish_centre
                if d.error or c is None or d.white_features is None:
                    return None
                if classify_rows(d.white_features, self.light).light != "white":
                    return None
                return (q.white.t, c)
        return None

    def uv_keypoints(self, seq: int) -> tuple[float, Keypoints] | None:
        """(time, keypoints) of UV frame seq, finalised or done ahead, if it is clean UV."""
        if seq in self._uv:
            return self._uv[seq]
        for q in self._q:  # a pair ahead, done but not finalised yet
            if q.pair.uv.seq == seq and q.done():
                d = q.detection()
                if d.error or d.keypoints is None or d.uv_features is None:
                    return None
                if classify_rows(d.uv_features, self.light).light != "uv":
                    return None
                return (q.uv.t, d.keypoints)
        return None

    def pending(self) -> list[Future[Any]]:
        return [p.fut for p in self._q if not p.done()]
