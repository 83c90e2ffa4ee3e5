"""The candidate blobs of a crop, measured together as one stack of patches, are each
exactly what a plain measure of that blob alone gives (`_reference`, below: one patch
cut from the image, the steps in the order docs/detection.md gives, written apart
from the stacked code): no patch's pixels, labels or dilation reach another's, in any
order, with or without a mask, at the image's edge or not. On crops of real
photographs (tests/photorig) with markers, glare and clipping."""

from __future__ import annotations

import math
import sys
from dataclasses import astuple
from pathlib import Path

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from photorig.crops import SURFACES, Crop, render

from rig.annotate import markers as mk
from rig.annotate.markers import (
    Z_FOUND,
    ColourModel,
    Marker,
    MarkerLimits,
    _blobs,
    _peaks,
    local_maps,
)

GREEN = ColourModel.from_catalog((90, 255, 120))
GLOW_CH = 2 - int(np.argmax(GREEN.ink_rgb))


def _reference(img, lm, peak, d, limits, mask, glow_ch):
    """One blob measured alone, step by step on its own patch (the image's edge cuts
    it): (marker or None, the pixels it claims or None, the patch's window)."""
    px, py, zv = peak
    hh, ww = lm.s.shape
    R = mk._patch_half(lm.inner)
    x0, y0, x1, y1 = max(0, px - R), max(0, py - R), min(ww, px + R + 1), min(hh, py + R + 1)
    box = (y0, y1, x0, x1)
    yy_, xx_ = np.mgrid[y0 - py : y1 - py, x0 - px : x1 - px]
    inside = np.ones(yy_.shape, bool) if mask is None else mask[y0:y1, x0:x1] > 0
    # surround: the band from the annulus' inner edge out, a least-squares plane through it
    band = (np.maximum(np.abs(yy_), np.abs(xx_)) >= lm.inner) & inside
    sw = lm.s[y0:y1, x0:x1].astype(np.float64)
    if band.sum() < 8:
        return None, None, box
    a = np.stack([np.ones(band.sum()), xx_[band], yy_[band]], axis=1).astype(np.float64)
    coef = np.linalg.lstsq(a, sw[band], rcond=None)[0]
    diff = sw - (coef[0] + coef[1] * xx_ + coef[2] * yy_)
    c = diff.astype(np.float32)
    ly, lx = py - y0, px - x0
    cp = float(c[max(0, ly - 1) : ly + 2, max(0, lx - 1) : lx + 2].max())
    spread = max(mk.SPREAD_FLOOR, float(np.std(diff[band])))
    if cp < mk.K_RAW * spread or not (zv >= mk.Z_EVIDENCE or cp / spread >= mk.K_RAW_THIN):
        return None, None, box
    # extent: the component above 0.3 of the peak that most of the peak's 3x3 is in
    t = 0.3 * cp
    grow = ((c > np.float32(t)) & inside).astype(np.uint8)
    lab = cv2.connectedComponents(grow, connectivity=8)[1]
    ids = lab[max(0, ly - 1) : ly + 2, max(0, lx - 1) : lx + 2]
    ids = ids[ids > 0]
    if ids.size == 0:
        return None, None, box
    own = lab == np.bincount(ids).argmax()
    area = int(own.sum())
    if limits is not None and not limits.min_area <= area <= limits.max_area:
        return None, None, box
    # colour: the core's mean over the ring's median (the ring: 2 px or more off the blob)
    ring = ~cv2.dilate(own.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & inside
    if ring.sum() < 6:
        return None, None, box
    roi = img[y0:y1, x0:x1].astype(np.float32)
    core = own & (c >= np.float32(mk.GLOW_CORE * float(c[own].max())))
    raw = roi[core].mean(axis=0) - np.median(roi[ring], axis=0)
    step = raw - raw.mean()
    nstep = float(np.linalg.norm(step))
    if raw[glow_ch] < mk.GLOW_FRAC * nstep or nstep < mk.CHROMA_FRAC * abs(float(raw.mean())):
        return None, None, box
    if nstep <= 0 or float(step @ d) / nstep < mk.HUE_COS:
        return None, None, box
    glare = float(np.median(roi[ring].min(axis=1)))
    if glare >= mk.GLARE_BAD:
        return None, own, box
    near = ((xx_**2 + yy_**2 <= (lm.inner - 1) ** 2) | own) & inside
    wgt = np.where(near, np.maximum(c - np.float32(0.5 * t), 0), 0).astype(np.float64)
    m = float(wgt.sum())
    if m <= 0:
        return None, own, box
    xx, yy = xx_ + px, yy_ + py
    cx, cy = float((wgt * xx).sum() / m), float((wgt * yy).sum() / m)
    cov = np.cov(np.stack([xx.ravel(), yy.ravel()]), aweights=wgt.ravel(), bias=True)
    l2, l1 = np.maximum(np.linalg.eigvalsh(cov), 0.0)
    return Marker(cx, cy, area, m, cp, 4 * math.sqrt(l1), 4 * math.sqrt(l2), 0.0, glare), own, box


def _same(a, b) -> bool:
    """The same decision, the same claimed pixels, and the same figures to rounding (the
    reference sums and solves in another order)."""
    (ma, ca, ba), (mb, cb, bb) = a, b
    if ba != bb or (ca is None) != (cb is None) or (ma is None) != (mb is None):
        return False
    if ca is not None and not np.array_equal(ca, cb):
        return False
    if ma is None:
        return True
    fa, fb = np.array(astuple(ma), float), np.array(astuple(mb), float)
    return bool(np.allclose(fa, fb, rtol=1e-9, atol=1e-9))


@settings(
    max_examples=30,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    c=st.builds(
        Crop,
        surface=st.sampled_from(SURFACES),
        pick=st.integers(0, 50),
        size=st.sampled_from([48, 80]),
        x=st.floats(3, 45),
        y=st.floats(3, 45),
        radius=st.floats(1.2, 4.0),
        contrast=st.floats(6.0, 30.0),
        noise=st.sampled_from([0.0, 2.0, 4.0]),
        glare=st.sampled_from([0.0, 250.0]),
    ),
    masked=st.booleans(),
    extra=st.lists(st.tuples(st.integers(0, 79), st.integers(0, 79)), max_size=6),
    seed=st.integers(0, 1000),
)
def test_together_equals_a_plain_measure_of_each(c, masked, extra, seed):
    img, _ = render(c)
    h, w = img.shape[:2]
    mask = None
    if masked:
        yy, xx = np.mgrid[0:h, 0:w]
        mask = (np.hypot(xx - w / 2, yy - h / 2) < 0.45 * w).astype(np.uint8) * 255
    lm = local_maps(img, GREEN, c.radius, mask)
    a = math.pi * c.radius**2
    lim = MarkerLimits(0.08 * a, 12 * a + 8 * c.radius, a)
    # the detector's peaks, and pixels anywhere (corners and edges too) taken as peaks
    peaks = _peaks(lm.z, Z_FOUND) + [(x % w, y % h, 4.0) for x, y in extra]
    order = np.random.default_rng(seed).permutation(len(peaks))
    peaks = [peaks[i] for i in order]
    d = GREEN.direction_bgr()
    together = _blobs(img, lm, peaks, d, lim, mask, GLOW_CH)
    alone = [_reference(img, lm, p, d, lim, mask, GLOW_CH) for p in peaks]
    assert all(_same(t, s) for t, s in zip(together, alone, strict=True))


def test_nothing_to_measure():
    img = np.full((30, 30, 3), 90, np.uint8)
    lm = local_maps(img, GREEN, 2.0)
    assert _blobs(img, lm, [], GREEN.direction_bgr(), None, None, GLOW_CH) == []
