"""The capture side's image check of a frame's light, row by row.

A rolling shutter exposes row r over [t + r·ρ, t + r·ρ + exposure] with
ρ = readout / rows. A light change at time T therefore lights the rows above
one way and the rows below the other, with a linear ramp between them: the
fraction of row r's exposure under the new light is

    w(r) = clip((t + r·ρ + exposure − T) / exposure, 0, 1),

which crosses 1/2 at the row r½ = (T − t − exposure/2) / ρ. Per row we keep the
mean of B, G and R (means blend linearly with the light, medians do not). With
the profiles of the last clean white and UV frames as references, w(r) is read
off the (G − B) profile row by row, a line is fitted to the ramp's rows, and r½
comes out with sub-row precision, even when the ramp is cut by the frame's edge.

A light change reaches every column of a row at once; a bright object moving into
the frame (a white dinner plate crossing the top rows) changes only the columns
it covers. So the means are also kept per vertical strip of the width, and
whether a pure-looking frame leaks the other light is decided from each row's
median share over the strips: a switch moves all strips of a row alike, an
object covering under half the width moves none of the median. The references
are replaced by every frame confirmed pure, so content that does cover the
whole width (slowly, as a dish moves) is only compared with the same rows a
frame or two earlier. Without references yet, the rows' colour class (violet = UV) still shows a
frame with both lights in it, only less precisely.

A lamp's reflection (glare: grey added over a local spot, saturating at its core)
pulls the strips it covers towards neutral, which the row colour would read as
white; a light switch changes every strip of a row. So a row's colour counts only
where its strips agree (all but one in eight), and the edge's ramp is read from
each row's median over the strips, as the leak is.

The row class follows rig.annotate.pairing's chroma test (log((G+8)/(B+8))
below −0.45 is UV: cheap 395 nm LEDs give every surface a violet cast), applied
to row means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rig.devices import Light

UV_BELOW = -0.45  # row chroma log((G+8)/(B+8)) under this: UV
DARK_BELOW = 10.0  # row max channel under this: unlit
LEAK = 0.06  # a row with this much of the other light in it is not pure
MIN_CONTRAST = 8.0  # rows where white and UV differ less in G − B say nothing about w
STRIPS = 8  # vertical strips of the width whose means are kept apart

_CLASS = (Light.WHITE, Light.UV, Light.OFF)


def row_means(image: np.ndarray, strips: int = STRIPS) -> np.ndarray:
    """(3, rows, strips) float32: the mean B, G and R of every row in each of
    `strips` vertical strips of (nearly) equal width.

    Each strip bit for bit cv2.reduce(strip, 1, REDUCE_AVG, CV_32F), which on a
    3-channel image is not vectorised (a sixth of the capture loop's time at 720p):
    the sums are exact integers either way, and REDUCE_AVG scales them by
    float32(1/width) as done here."""
    h, w = image.shape[:2]
    strips = max(1, min(strips, w))
    if w % strips == 0 and image.flags.c_contiguous and image.ndim == 3:
        # equal strips of a whole frame: row r's strip s is one run of memory, so the
        # frame is seen as rows·strips rows of one strip each and summed in one go
        # (the same exact integer sums, scaled as below, with one call per fold, not 8)
        sums = _row_sums(image.reshape(h * strips, w // strips, 3))
        out = sums.reshape(h, strips, 3).transpose(2, 0, 1).astype(np.float32, order="C")
        out *= np.float32(1.0 / (w // strips))
        return out
    edges = np.linspace(0, w, strips + 1).round().astype(int)
    out = np.empty((3, h, strips), np.float32)
    for i in range(strips):
        part = image[:, edges[i] : edges[i + 1]]
        sums = _row_sums(part).T.astype(np.float32)
        sums *= np.float32(1.0 / part.shape[1])
        out[:, :, i] = sums
    return out


def _row_sums(image: np.ndarray) -> np.ndarray:
    """(rows, 3) exact per-row channel sums: the row folded in halves with saturating
    uint16 adds (vectorised) while no element can exceed 65535, then reduced."""
    a = image
    cols = 1  # the most image columns one element of `a` holds
    while a.shape[1] > 1 and cols * 3 * 255 <= 65535:
        half = a.shape[1] // 2
        s = cv2.add(a[:, :half], a[:, half : 2 * half], dtype=cv2.CV_16U)
        if a.shape[1] % 2:  # the odd column joins the first: it then holds up to 3 × cols
            s[:, :1] = cv2.add(s[:, :1], a[:, 2 * half :], dtype=cv2.CV_16U)
            cols *= 3
        else:
            cols *= 2
        a = s
    out = cv2.reduce(np.ascontiguousarray(a), 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F)
    return np.asarray(out).reshape(image.shape[0], 3)


def _strips(means: np.ndarray) -> np.ndarray:
    """Means as (3, rows, strips); a (3, rows) profile is one strip."""
    return means if means.ndim == 3 else means[:, :, None]


def _whole_rows(means: np.ndarray) -> np.ndarray:
    """(3, rows): the mean over the strips (the whole row, for equal strips)."""
    return means.mean(axis=2) if means.ndim == 3 else means


def _classes(means: np.ndarray) -> np.ndarray:
    """Per row (and strip, for strip means) 0 white, 1 UV, 2 dark."""
    b, g = means[0], means[1]
    chroma = np.log((g + 8.0) / (b + 8.0))
    value = means.max(axis=0)
    return np.where(value < DARK_BELOW, 2, np.where(chroma < UV_BELOW, 1, 0))


def row_classes(means: np.ndarray) -> np.ndarray:
    """Per row 0 white, 1 UV, 2 dark, 3 split (strip means only).

    An LED lights every column of a row; a glare spot (a lamp's reflection, added
    grey that pulls a violet strip towards neutral), a blue print or a glowing label
    covers only some. So a row is white or UV only when its lit strips agree, all but
    one in eight; where they disagree something local covers part of the row and
    the row says nothing about the light (split). A row whose strips are all dark
    is dark; one whose strips are mostly dark is split too: light in a few strips of
    an unlit row is local (a lamp's reflection with the LEDs off), and a switch lights
    every strip of a row that any light shows. A (3, rows) profile is classed as one
    strip."""
    if means.ndim == 2 or means.shape[2] == 1:
        return _classes(_whole_rows(means))
    cls = _classes(means)
    white, uv = (cls == 0).sum(axis=1), (cls == 1).sum(axis=1)
    lit = white + uv
    allow = lit // 8
    agree = np.where(uv <= allow, 0, np.where(white <= allow, 1, 3))
    return np.where(lit == 0, 2, np.where(2 * lit < cls.shape[1], 3, agree))


@dataclass(frozen=True)
class Edge:
    """A light change seen in a frame: `before` in the rows above, `after` below."""

    before: Light
    after: Light
    row: float  # r½, sub-row, may lie outside 0..rows-1 when the ramp is cut
    precise: bool  # from the weights against references (else from the row classes)
    rows_fitted: int = 0
    slope: float = 0.0  # d w / d row on the ramp = ρ / exposure (0 when not fitted)

    def time(self, t0: float, exposure_s: float, readout_s: float, rows: int) -> float:
        """When the LEDs changed, from the frame's exposure start and rolling shutter."""
        return t0 + self.row * readout_s / rows + exposure_s / 2


@dataclass(frozen=True)
class RowVerdict:
    light: str  # white | uv | dark | mixed
    reason: str
    edge: Edge | None = None


def _fit_half_row(w: np.ndarray, valid: np.ndarray) -> tuple[float, int, float] | None:
    """r½ of a ramp w(r) rising through the frame: a line through its rows."""
    ramp = valid & (w > 0.04) & (w < 0.96)
    # the ramp is one run of rows; shorter runs elsewhere are scene noise
    f = np.concatenate([[False], ramp, [False]])
    d = np.flatnonzero(f[1:] != f[:-1])
    runs = list(zip(d[::2], d[1::2], strict=True))
    rows = np.arange(0)
    if runs:
        a0, b0 = max(runs, key=lambda r: r[1] - r[0])
        rows = np.arange(a0, b0)
    if rows.size >= 2:
        a, b = np.polyfit(rows.astype(np.float64), w[rows].astype(np.float64), 1)
        if a > 1e-6:
            return (0.5 - b) / a, int(rows.size), float(a)
    # a ramp narrower than two rows: interpolate the crossing
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return None
    ws = w[idx]
    above = np.flatnonzero(ws >= 0.5)
    if above.size == 0 or above[0] == 0:
        return None
    i1 = above[0]
    r0, r1, w0, w1 = idx[i1 - 1], idx[i1], ws[i1 - 1], ws[i1]
    return float(r0 + (0.5 - w0) * (r1 - r0) / max(w1 - w0, 1e-6)), 2, 0.0


def row_nanmedian(x: np.ndarray) -> np.ndarray:
    """np.nanmedian(x, axis=1) bit for bit (NaN where a row is all NaN), for the few
    columns of the strips: NumPy takes a masked-array path there that costs more than
    the rest of the row check. The same steps: sort (NaN last), the middle one or
    two of the row's non-NaN values, (low + high) / 2 in the array's precision."""
    s = np.sort(x, axis=1)
    k = np.count_nonzero(~np.isnan(x), axis=1)
    h = k // 2
    lo = np.where(k % 2 == 1, h, h - 1)
    rows = np.arange(x.shape[0])
    low, high = s[rows, np.maximum(lo, 0)], s[rows, np.minimum(h, x.shape[1] - 1)]
    med = low + high
    med /= 2
    med[k == 0] = np.nan
    return med


def _band_from(flags: np.ndarray, top: bool) -> int:
    """Length of the run of True rows starting at the top (or bottom) edge."""
    f = flags if top else flags[::-1]
    off = np.flatnonzero(~f)
    return int(off[0]) if off.size else int(f.size)


def _most(cls: np.ndarray) -> int:
    """The commonest class of some rows, split rows left out."""
    return int(np.bincount(cls[cls != 3], minlength=3).argmax())


def _other_band(cls: np.ndarray, major: int, min_rows: int, top: bool) -> int:
    """Rows from the top (or bottom) edge up to the last one of another class than
    `major` in the run of rows not of it, when that run holds at least `min_rows`
    rows of another class (split rows in it are no evidence either way); else 0."""
    c = cls if top else cls[::-1]
    run = c[: _band_from(c != major, top=True)]
    other = np.flatnonzero(run != 3)
    return int(other[-1]) + 1 if other.size >= min_rows else 0


class RowCheck:
    """Checks frames against the last clean white and UV row profiles."""

    def __init__(self, leak: float = LEAK) -> None:
        self.leak = leak
        self.refs: dict[Light, np.ndarray] = {}  # G − B of whole rows
        self.strip_refs: dict[Light, np.ndarray] = {}  # G − B per row and strip

    def reference(self, light: Light, means: np.ndarray) -> None:
        """A frame known to be lit by `light` alone (its profile becomes the reference)."""
        if light in (Light.WHITE, Light.UV):
            whole, strips = _whole_rows(means), _strips(means)
            self.refs[light] = (whole[1] - whole[0]).astype(np.float32)
            self.strip_refs[light] = (strips[1] - strips[0]).astype(np.float32)

    def _leak(self, means: np.ndarray, frm: Light, to: Light) -> tuple[np.ndarray, np.ndarray]:
        """Per row the median over the strips of the share of `to` light, and whether
        enough strips had the contrast to say (a light change moves every strip of
        a row alike; an object moving in moves only those it covers)."""
        strips = _strips(means)
        a, b = self.strip_refs[frm], self.strip_refs[to]
        if a.shape != strips.shape[1:] or b.shape != a.shape:
            return self._weights(means, frm, to)
        d = b - a
        ok = np.abs(d) >= MIN_CONTRAST
        ws = np.where(ok, (strips[1] - strips[0] - a) / np.where(ok, d, 1.0), np.nan)
        enough = ok.sum(axis=1) >= min(2, ok.shape[1])
        med = row_nanmedian(np.where(enough[:, None], ws, 0.0))
        share = np.where(enough, med, 0.0).astype(np.float32)
        # one row's scene change (a dish edge moving) must not look like a ramp
        return cv2.medianBlur(share.reshape(-1, 1), 3).ravel(), enough

    def _weights(self, means: np.ndarray, frm: Light, to: Light) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.refs[frm], self.refs[to]
        means = _whole_rows(means)
        f = means[1] - means[0]
        d = b - a
        valid = np.abs(d) >= MIN_CONTRAST
        w = np.where(valid, (f - a) / np.where(valid, d, 1.0), 0.0)
        # one row's scene change (a dish edge moving) must not look like a ramp
        w = cv2.medianBlur(w.astype(np.float32).reshape(-1, 1), 3).ravel()
        return w, valid

    def _has_refs(self, shape: tuple[int, ...]) -> bool:
        return all(
            lt in self.refs and self.refs[lt].shape == shape[1:2] for lt in (Light.WHITE, Light.UV)
        )

    def check(self, means: np.ndarray) -> RowVerdict:
        n = means.shape[1]
        cls = row_classes(means)
        counts = np.bincount(cls, minlength=4)[:3]
        if not counts.any():  # every row split: the whole rows' colour is all there is
            cls = _classes(_whole_rows(means))
            counts = np.bincount(cls, minlength=3)
        major = int(np.argmax(counts))
        min_rows = max(2, int(math.ceil(0.01 * n)))
        top = _other_band(cls, major, min_rows, top=True)
        bottom = _other_band(cls, major, min_rows, top=False)
        if top or bottom:
            if top >= bottom:
                before, after = _CLASS[_most(cls[:top])], _CLASS[major]
            else:
                before, after = _CLASS[major], _CLASS[_most(cls[n - bottom :])]
            edge = self._edge(means, before, after, float(top if top >= bottom else n - bottom))
            return RowVerdict(
                "mixed",
                f"rows {'0-' + str(top) if top >= bottom else str(n - bottom) + '-' + str(n)} "
                f"of {n} lit {(before if top >= bottom else after).value}, the rest "
                f"{_CLASS[major].value}",
                edge,
            )
        light = _CLASS[major]
        if light == Light.OFF or not self._has_refs(means.shape):
            return RowVerdict(
                {Light.WHITE: "white", Light.UV: "uv", Light.OFF: "dark"}[light], "row colour"
            )
        other = Light.UV if light == Light.WHITE else Light.WHITE
        w, valid = self._leak(means, light, other)
        leaky = valid & (w > self.leak)
        top = _band_from(leaky | ~valid, top=True) if valid[:min_rows].any() else 0
        bottom = _band_from(leaky | ~valid, top=False) if valid[-min_rows:].any() else 0
        # a band of rows with no contrast is no evidence: count only leaky rows in it
        top = top if leaky[:top].sum() >= min_rows else 0
        bottom = bottom if leaky[n - bottom :].sum() >= min_rows else 0
        if top or bottom:
            if top >= bottom:
                edge = self._edge(means, other, light, None)
                where = f"rows 0-{top}"
            else:
                edge = self._edge(means, light, other, None)
                where = f"rows {n - bottom}-{n}"
            peak = float(w[:top].max() if top >= bottom else w[n - bottom :].max())
            return RowVerdict(
                "mixed",
                f"{where} of {n} have up to {100 * peak:.0f}% {other.value} light in a "
                f"{light.value} frame",
                edge,
            )
        return RowVerdict(light.value if light != Light.OFF else "dark", "rows against references")

    def _edge(self, means: np.ndarray, before: Light, after: Light, coarse: float | None) -> Edge:
        lit = (Light.WHITE, Light.UV)
        if before in lit and after in lit and before != after and self._has_refs(means.shape):
            w, valid = self._leak(means, before, after)
            fit = _fit_half_row(w, valid)
            if fit is not None:
                return Edge(before, after, fit[0], True, fit[1], fit[2])
        return Edge(before, after, coarse if coarse is not None else 0.0, False)
