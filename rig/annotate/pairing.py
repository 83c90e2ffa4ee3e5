"""Which light lit a frame, and which UV frame goes with which white frame.

The light is read from the frame's label (switch timestamps) and from the
image itself, row by row: a rolling shutter reads rows top to bottom, so a
switch during exposure or readout lights the top rows with one light and the
bottom rows with the other. Per row we take the median of log((G+8)/(B+8)):
under UV every surface is violet (green far below blue), under white light
every surface keeps its own colour, which for cloths, felt, racks, rails and
dishes is never that violet. The median ignores the glowing ink and glare
spots. A frame is mixed when rows of both kinds are present, or when a UV
frame's rows drift from its own UV level (white light leaking in).

Pairs: each UV frame with an adjacent white frame (the next or previous
sequence number, no more than 1.5 frame periods apart), never a mixed, dark or
unknown one. Greedy left-to-right matching is a maximum matching on a chain.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from rig.annotate.markers import downsample

LIGHTS = ("white", "uv", "mixed", "dark")
RELIABLE_SOURCES = ("switch_timestamps", "hardware", "strobe")


@dataclass(frozen=True)
class LightModel:
    uv_below: float = -0.45  # row median of log((G+8)/(B+8)) under this: lit by UV
    dark_below: float = 10.0  # row median of max(B, G, R) under this: unlit
    leak: float = 0.30  # a UV row this far above the frame's own UV level has white light in it
    min_rows_frac: float = 0.02  # bands thinner than this fraction of the rows are ignored
    source: str = "default"

    def to_dict(self) -> dict[str, object]:
        return {
            "uv_below": round(self.uv_below, 4),
            "dark_below": self.dark_below,
            "leak": self.leak,
            "min_rows_frac": self.min_rows_frac,
            "source": self.source,
        }


def row_features(
    img_bgr: np.ndarray, max_width: int = 160, small: np.ndarray | None = None
) -> np.ndarray:
    """(2, rows) float32: per-row median chroma log((G+8)/(B+8)) and median max channel.

    Computed on a copy at most max_width wide (pass `small` if one is at hand)."""
    if small is None:
        f = 1
        while img_bgr.shape[1] // (f * 2) >= max_width:
            f *= 2
        small = downsample(img_bgr, f) if f > 1 else img_bgr
    b, g, r = cv2.split(np.ascontiguousarray(small))
    chroma = cv2.log((g.astype(np.float32) + 8.0) / (b.astype(np.float32) + 8.0))
    v = cv2.max(cv2.max(b, g), r)
    mid = small.shape[1] // 2  # the upper median: np.partition is 10x faster than np.median here
    return np.stack(
        [
            np.partition(chroma, mid, axis=1)[:, mid],
            np.partition(v, mid, axis=1)[:, mid].astype(np.float32),
        ]
    ).astype(np.float32)


@dataclass(frozen=True)
class LightVerdict:
    light: str  # white | uv | mixed | dark
    reason: str
    rows_other: float = 0.0  # fraction of rows not under the majority light


def _bands(flags: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True as (start, end) half-open intervals."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    d = np.flatnonzero(f[1:] != f[:-1])
    return [(int(a), int(b)) for a, b in zip(d[::2], d[1::2], strict=True)]


def _edge_bands(flags: np.ndarray, min_rows: int) -> list[tuple[int, int]]:
    """Bands of flagged rows that touch the first or the last row. A rolling shutter
    mixes lights from an edge inwards; a band in the middle is the scene (a glare
    spot, a bright object), not the light."""
    n = flags.size
    return [b for b in _bands(flags) if (b[0] == 0 or b[1] == n) and b[1] - b[0] >= min_rows]


def classify_rows(
    features: np.ndarray, model: LightModel, *, leak_check: bool = True
) -> LightVerdict:
    chroma, value = features[0], features[1]
    n = chroma.size
    cls = np.where(
        value < model.dark_below, 2, np.where(chroma < model.uv_below, 1, 0)
    )  # 0 w, 1 uv, 2 dark
    counts = np.bincount(cls, minlength=3)
    major = int(np.argmax(counts))
    names = ("white", "uv", "dark")
    min_rows = max(1, int(math.ceil(model.min_rows_frac * n)))
    bands = _edge_bands(cls != major, min_rows)
    if bands:
        b = bands[0]
        lit = sorted({names[major], *(names[int(c)] for c in cls[b[0] : b[1]])})
        return LightVerdict(
            "mixed",
            f"rows {100 * b[0] // n}-{100 * b[1] // n}% lit differently from the rest "
            f"({' and '.join(lit)})",
            (b[1] - b[0]) / n,
        )
    if major == 1 and leak_check:
        level = float(np.median(chroma))
        leak = (chroma > level + model.leak) & (value >= model.dark_below)
        bands = _edge_bands(leak, min_rows)
        if bands:
            b = bands[0]
            return LightVerdict(
                "mixed",
                f"UV frame with white light in rows {100 * b[0] // n}-{100 * b[1] // n}%",
                (b[1] - b[0]) / n,
            )
    return LightVerdict(names[major], "image", float(counts.sum() - counts[major]) / n)


class LightChecker:
    """classify_rows plus a temporal reference for UV frames: the row profile of the
    last clean UV frame. Under UV every row is violet whatever the scene, so a band
    at the top or bottom whose chroma rose above the reference is white light that
    leaked into the exposure (the rolling shutter's first or last rows)."""

    def __init__(
        self,
        model: LightModel,
        leak_vs_reference: float = 0.065,
        white_chroma_drop: float = 0.03,
        white_value_drop: float = 0.04,
    ) -> None:
        self.model = model
        self.leak_ref = leak_vs_reference
        self.white_chroma_drop = white_chroma_drop
        self.white_value_drop = white_value_drop
        self._uv_ref: np.ndarray | None = None
        self._white_ref: np.ndarray | None = None

    def check_any(self, features: np.ndarray) -> LightVerdict:
        """For frames without a trusted label: whichever light the rows say, checked
        against that light's reference."""
        v = classify_rows(features, self.model, leak_check=False)
        if v.light == "white":
            return self.check_white(features)
        if v.light == "uv":
            return self.check(features)
        return v

    def check_white(self, features: np.ndarray) -> LightVerdict:
        """A white frame against the last clean white frame: UV light in its first or last
        rows makes them both dimmer and more violet. Scene changes do not do both at once
        (a dish or glare arriving brightens, fog or glare leaving makes greener)."""
        v = classify_rows(features, self.model)
        if v.light != "white":
            return v
        ref = self._white_ref
        if ref is not None and ref.shape == features.shape:
            n = ref.shape[1]
            min_rows = max(1, int(math.ceil(self.model.min_rows_frac * n)))
            dc = features[0] - ref[0]
            dv = features[1] / np.maximum(ref[1], 1.0) - 1.0
            hit = (dc < -self.white_chroma_drop) & (dv < -self.white_value_drop)
            for b in _edge_bands(hit, min_rows):
                if b[1] - b[0] <= n // 2:
                    return LightVerdict(
                        "mixed",
                        f"white frame dimmer and more violet than the last white frame in rows "
                        f"{100 * b[0] // n}-{100 * b[1] // n}%: UV light during readout",
                        (b[1] - b[0]) / n,
                    )
        self._white_ref = features.copy()
        return v

    def check(self, features: np.ndarray) -> LightVerdict:
        ref = self._uv_ref
        has_ref = ref is not None and ref.shape == features[0].shape
        # with a reference, the leak test against it replaces the frame-internal one
        v = classify_rows(features, self.model, leak_check=not has_ref)
        if v.light != "uv":
            return v
        if has_ref:
            assert ref is not None
            n = ref.size
            min_rows = max(1, int(math.ceil(self.model.min_rows_frac * n)))
            up = features[0] - ref > self.leak_ref
            for b in _edge_bands(up, min_rows):
                return LightVerdict(
                    "mixed",
                    f"UV frame brighter in green than the last UV frame in rows "
                    f"{100 * b[0] // n}-{100 * b[1] // n}%: white light during readout",
                    (b[1] - b[0]) / n,
                )
        self._uv_ref = features[0].copy()
        return v


def calibrate_light(
    white: Iterable[np.ndarray], uv: Iterable[np.ndarray], prior: LightModel
) -> LightModel:
    """Put the UV threshold midway between the session's white and UV row levels."""
    w = [float(np.median(f[0])) for f in white]
    u = [float(np.median(f[0])) for f in uv]
    if len(w) < 3 or len(u) < 3:
        return prior
    lo_w = float(np.percentile(w, 5))
    hi_u = float(np.percentile(u, 95))
    if lo_w - hi_u < 0.3:
        return prior  # not separable: keep the default
    return LightModel(
        uv_below=(lo_w + hi_u) / 2,
        dark_below=prior.dark_below,
        leak=prior.leak,
        min_rows_frac=prior.min_rows_frac,
        source="calibrated",
    )


# --- pairing ------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameRef:
    """What pairing needs to know about a frame."""

    seq: int
    t: float  # exposure start, s
    light: str  # white | uv | mixed | dark | unknown
    reason: str = ""


@dataclass(frozen=True)
class Pair:
    uv: FrameRef
    white: FrameRef

    @property
    def key(self) -> tuple[int, int]:
        return (self.white.seq, self.uv.seq)


@dataclass(frozen=True)
class Unpaired:
    frame: FrameRef
    reason: str


class Pairer:
    """Streams frames in sequence order; yields Pair and Unpaired as they are decided."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._pending: FrameRef | None = None

    def _close(self, f: FrameRef) -> Unpaired:
        return Unpaired(f, "no adjacent clean frame of the other light")

    def push(self, f: FrameRef) -> Iterator[Pair | Unpaired]:
        clean = f.light in ("white", "uv")
        p = self._pending
        if not clean:
            if p is not None:
                yield self._close(p)
                self._pending = None
            yield Unpaired(f, f.reason or f.light)
            return
        if (
            p is not None
            and f.seq == p.seq + 1
            and f.light != p.light
            and f.t - p.t <= 1.5 * self.period_s + 1e-9
        ):
            self._pending = None
            uv, white = (p, f) if p.light == "uv" else (f, p)
            yield Pair(uv, white)
            return
        if p is not None:
            yield self._close(p)
        self._pending = f

    def finish(self) -> Iterator[Unpaired]:
        if self._pending is not None:
            yield self._close(self._pending)
            self._pending = None


def pair_frames(frames: Iterable[FrameRef], period_s: float) -> tuple[list[Pair], list[Unpaired]]:
    """Convenience: the whole list at once."""
    pr = Pairer(period_s)
    pairs: list[Pair] = []
    left: list[Unpaired] = []
    for f in sorted(frames, key=lambda x: x.seq):
        for out in pr.push(f):
            (pairs if isinstance(out, Pair) else left).append(out)  # type: ignore[arg-type]
    left.extend(pr.finish())
    return pairs, left


def label_light(meta: dict[str, object] | None) -> tuple[str, str]:
    """The frame's light from its /camera/frame label: (light or 'unknown', reason)."""
    if not meta:
        return "unknown", "no /camera/frame record"
    light = meta.get("light")
    source = str(meta.get("light_source", ""))
    if light not in LIGHTS:
        return "unknown", f"label {light!r}"
    if source and source not in RELIABLE_SOURCES:
        return "unknown", f"label source {source!r} not trusted"
    return str(light), str(meta.get("light_reason", "")) or "label"
