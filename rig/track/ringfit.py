"""One ring search of the dish tracker (rig.track.dish): around a prior centre, the
window at the work resolution, rays over the radius band (or near a guide outline),
each colour step weighted by how much it looks like the dish's outline, the closed
ring of strongest edges, a robust polar Fourier fit of it, and the same outline
located on the full-resolution edge. The tracker decides where to search and what to
keep; this only measures."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from rig.track.floor import FloorModel, View, Window
from rig.track.rings import ORDER, Rays, floor_weight, ring_path, silhouette_weight, snap

if TYPE_CHECKING:
    from rig.track.dish import TrackerConfig


@dataclass(frozen=True)
class PassState:
    """What the floor model needs from the pass that gave a fix."""

    win: Window
    work: np.ndarray
    centre: tuple[float, float]  # outline's centre, work pixels
    r_max: float  # outline's largest radius, work pixels
    outline: np.ndarray  # (2, points): the fitted outline, full-res px


@dataclass(frozen=True)
class DishFix:
    """One white frame's answer, in full-resolution pixels."""

    found: bool
    centre_px: tuple[float, float]  # centre of the outline's box
    radius_px: float  # mean radius of the outline
    box_px: tuple[float, float, float, float]  # x0, y0, x1, y1 of the outline
    confidence: float  # 0..1
    edges: int  # rays whose edge agrees with the outline

    @staticmethod
    def none() -> DishFix:
        return DishFix(False, (math.nan, math.nan), math.nan, (math.nan,) * 4, 0.0, 0)


class RingFit:
    """The ring search at one configuration (the tracker's, or its coarse probe's)."""

    def __init__(self, cfg: TrackerConfig, probe: bool = False) -> None:
        self.cfg = cfg
        self._is_probe = probe
        self._coarse = Rays.around(cfg.rays)
        self._fine = Rays.around(cfg.fine_rays * cfg.rays)
        self._cos, self._sin = self._coarse.cos, self._coarse.sin
        k = np.arange(1, ORDER + 1)
        dense = np.linspace(0, 2 * math.pi, 240, endpoint=False)
        dang = dense[:, None] * k[None]
        self._dense_basis = np.hstack([np.ones((dense.size, 1)), np.cos(dang), np.sin(dang)])
        self._dense_cs = np.cos(dense), np.sin(dense)
        self.floor: FloorModel | None = None
        self._view: View | None = None

    def run(
        self,
        image: np.ndarray,
        centre: tuple[float, float],
        r_exp: float,
        guide: np.ndarray | None,
        floor: FloorModel | None,
        view: View | None,
    ) -> tuple[DishFix, PassState | None]:
        """`_pass` with this frame's floor model and view (None: colour edges only)."""
        self.floor, self._view = floor, view
        try:
            return self._pass(image, centre, r_exp, guide)
        finally:
            self.floor, self._view = None, None

    def _pass(
        self,
        image: np.ndarray,
        centre: tuple[float, float],
        r_exp: float,
        guide: np.ndarray | None = None,
    ) -> tuple[DishFix, PassState | None]:
        """One search around `centre`: over the whole radius band (a closed ring by
        dynamic programming), or, given `guide` (the outline expected per ray, full-res
        px: the last fix's shape), only within a few work pixels of it (each ray's
        strongest outline edge there; the robust fit rejects the rest)."""
        cfg = self.cfg
        # small dishes (small frames, high camera) keep at least ~20 work pixels of radius;
        # large ones (a dinner plate on a low camera) work coarser, keeping >= 40, so the
        # cost (the window and the floor model's part of it) stays bounded
        s = max(1, int(round(r_exp / cfg.work_radius)))
        h, w = image.shape[:2]
        if not (math.isfinite(centre[0]) and math.isfinite(centre[1])) or r_exp <= 2:
            return DishFix.none(), None
        r_hi_full = cfg.band[1] * r_exp + 2 * s
        x0 = int(math.floor(centre[0] - r_hi_full)) // s * s
        y0 = int(math.floor(centre[1] - r_hi_full)) // s * s
        x1 = int(math.ceil(centre[0] + r_hi_full)) + s
        y1 = int(math.ceil(centre[1] + r_hi_full)) + s
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        cx1 = cx0 + (cx1 - cx0) // s * s
        cy1 = cy0 + (cy1 - cy0) // s * s
        if cx1 - cx0 < 4 * s or cy1 - cy0 < 4 * s:
            return DishFix.none(), None
        crop = image[cy0:cy1, cx0:cx1]
        work = (
            cv2.resize(crop, ((cx1 - cx0) // s, (cy1 - cy0) // s), interpolation=cv2.INTER_AREA)
            if s > 1
            else crop
        )
        # full-res coordinate of work pixel i: c0 + s·i + (s−1)/2
        off = np.array([cx0 + (s - 1) / 2, cy0 + (s - 1) / 2])
        pc = (np.asarray(centre, np.float64) - off) / s  # prior centre in work pixels
        r_e = r_exp / s
        step = 0.5
        if guide is None:
            band = np.arange(cfg.band[0] * r_e, cfg.band[1] * r_e + step, step)
            radii = np.broadcast_to(band[None, :], (cfg.rays, band.size))
        else:
            reach = np.arange(-cfg.guide_reach, cfg.guide_reach + step / 2, step)
            radii = guide[:, None] / s + reach[None, :]
        px = pc[0] + radii * self._cos[:, None]
        py = pc[1] - radii * self._sin[:, None]  # y down: angle counter-clockwise
        prof = cv2.remap(
            work,
            px.astype(np.float32),
            py.astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(np.float32)  # (rays, samples, 3)
        wh = work.shape[1] - 1, work.shape[0] - 1
        inside = (px >= 0) & (px <= wh[0]) & (py >= 0) & (py <= wh[1])
        # the image border is not the dish's edge: candidates there are invalid
        inside &= (cx0 > 0) | (px >= 1)
        d = 2  # the colour step over ±1 work pixel
        step_mag = np.zeros(px.shape, np.float32)
        step_mag[:, d:-d] = np.linalg.norm(prof[:, 2 * d :] - prof[:, : -2 * d], axis=2)
        step_mag[~inside] = 0
        win = Window(cx0, cy0, s, work.shape[1], work.shape[0])
        weight = self._outline_weight(prof, win, px, py, d + 1)
        step_mag *= weight
        if guide is None:
            path = ring_path(step_mag, prof, step, cfg.noise_floor)
            path_r, path_s = snap(step_mag, path, radii, step, cfg.noise_floor)
        else:  # the same ring search, within a few work pixels of the guide only
            path = ring_path(step_mag, prof, step, cfg.noise_floor)
            path_r, path_s = snap(step_mag, path, radii, step, cfg.noise_floor)
        fit = self._fit(path_r, path_s)
        outer = step_mag
        for _ in range(3):
            if guide is not None or fit is None or fit[0][0] >= cfg.radius_range[0] * r_e:
                break
            # a ring smaller than the dish can look (a cup's inner rim, a pattern on a
            # plate, both edges of a painted band): the outline lies outside it, so
            # search again beyond it
            ring = self._coarse.basis @ fit[0]
            outer = np.where(radii > ring[:, None] + 1.0, outer, 0)
            path = ring_path(outer, prof, step, cfg.noise_floor)
            fit = self._fit(*snap(outer, path, radii, step, cfg.noise_floor))
        if fit is None:
            return DishFix.none(), None
        coef, agree, resid, good = fit
        # outline in work pixels around pc
        rr = self._dense_basis @ coef
        ox = pc[0] + rr * self._dense_cs[0]
        oy = pc[1] - rr * self._dense_cs[1]
        bx0, bx1 = float(ox.min()), float(ox.max())
        by0, by1 = float(oy.min()), float(oy.max())
        fine = (
            self._refine(image, off + s * pc, s * coef, s, good, weight, s * radii[:, 0], s * step)
            if s > 1 and not self._is_probe
            else None
        )
        if fine is not None:  # the same outline located on the full-resolution pixels
            rr = self._dense_basis @ fine
            fx = off[0] + s * pc[0] + rr * self._dense_cs[0]
            fy = off[1] + s * pc[1] - rr * self._dense_cs[1]
            box = (float(fx.min()), float(fy.min()), float(fx.max()), float(fy.max()))
        else:
            box = (off[0] + s * bx0, off[1] + s * by0, off[0] + s * bx1, off[1] + s * by1)
        valid_rays = int(np.count_nonzero(inside.any(axis=1)))
        frac = agree / max(1, valid_rays)
        conf = float(frac * math.exp(-((resid / max(0.5, 0.02 * coef[0])) ** 2) / 8))
        if valid_rays < cfg.rays * 0.4:
            conf *= valid_rays / (cfg.rays * 0.4)
        lo, hi = cfg.radius_range
        if not lo * r_e <= coef[0] <= hi * r_e:
            conf = min(conf, 0.5 * cfg.min_confidence)  # not the dish: another ring
        found = conf >= cfg.min_confidence
        fix = DishFix(
            found,
            (float(box[0] + box[2]) / 2, float(box[1] + box[3]) / 2),
            float(s * coef[0]),
            (float(box[0]), float(box[1]), float(box[2]), float(box[3])),
            conf,
            agree,
        )
        outline = (
            np.stack([fx, fy]) if fine is not None else np.stack([off[0] + s * ox, off[1] + s * oy])
        )
        state = PassState(
            win,
            work,
            ((bx0 + bx1) / 2, (by0 + by1) / 2),
            float(np.hypot(ox - pc[0], oy - pc[1]).max()),
            outline,
        )
        return fix, state

    def _outline_weight(
        self,
        prof: np.ndarray,
        win: Window,
        px: np.ndarray,
        py: np.ndarray,
        off: int,
    ) -> np.ndarray:
        """Per ray sample, how much an edge there looks like the dish's outline: by
        the floor model where it knows the floor on both sides, else by colour."""
        weight = silhouette_weight(prof, off)
        if self.floor is None or self._view is None:
            return weight
        d, k = self.floor.distance(self._view, win, px, py, prof)
        return floor_weight(d, k, off, self.floor.scale(2 * self.cfg.noise_floor), weight)

    def _fit(
        self,
        path_r: np.ndarray,
        path_s: np.ndarray,
        basis: np.ndarray | None = None,
        tols: tuple[float, ...] | None = None,
    ) -> tuple[np.ndarray, int, float, np.ndarray] | None:
        """Polar Fourier outline through the ring path, by iteratively reweighted least
        squares: rays where the path jumped onto clutter get no weight."""
        basis = self._coarse.basis if basis is None else basis
        ok = path_s > 0
        if np.count_nonzero(ok) < 2 * ORDER + 6:
            return None
        w = ok.astype(np.float64)
        coef = np.zeros(basis.shape[1])
        res = np.zeros_like(path_r)
        tol = 0.0
        eye = 1e-9 * np.eye(basis.shape[1])
        for it in range(4 if tols is None else len(tols)):
            bw = basis * w[:, None]
            coef = np.linalg.solve(bw.T @ basis + eye, bw.T @ path_r)
            res = np.abs(path_r - basis @ coef)
            # the tolerance tightens from a fraction of the radius to ~1 work pixel
            tol = max(1.0, coef[0] * (0.08, 0.04, 0.025, 0.02)[it]) if tols is None else tols[it]
            w = np.where(ok & (res < tol), (1 - (res / tol) ** 2) ** 2, 0.0)
            if np.count_nonzero(w) < 2 * ORDER + 6:
                return None
        good = w > 0
        agree = int(np.count_nonzero(good))
        resid = float(np.sqrt(np.mean(res[good] ** 2)))
        return coef, agree, resid, good

    def _refine(
        self,
        image: np.ndarray,
        centre: np.ndarray,
        coef: np.ndarray,
        s: int,
        good: np.ndarray,
        weight: np.ndarray,
        start: np.ndarray,
        step: float,
    ) -> np.ndarray | None:
        """The coarse outline (full-res px around `centre`) moved onto the full-resolution
        edge: per ray that agreed with the coarse fit, the peak of the colour step
        (weighted as the coarse pass weighed it) within about a coarse pixel of the
        coarse radius, then the series fitted again. The coarse pass chose which edge
        is the outline; this only says where it is to a fraction of a full pixel."""
        rays = self._fine
        r_c = rays.basis @ coef
        reach = s + 1.0
        k = np.arange(-reach, reach + 0.25, 0.5)
        rr = r_c[:, None] + k[None]
        px = centre[0] + rr * rays.cos[:, None]
        py = centre[1] - rr * rays.sin[:, None]
        h, w = image.shape[:2]
        # fine ray j lies between coarse rays j // m and the next one
        m = self.cfg.fine_rays
        ok = np.repeat(good, m)
        ok &= np.repeat(np.roll(good, -1), m) | (np.arange(ok.size) % m == 0)
        ok &= (px.min(axis=1) >= 0) & (py.min(axis=1) >= 0)
        ok &= (px.max(axis=1) <= w - 1) & (py.max(axis=1) <= h - 1)
        if np.count_nonzero(ok) < 2 * ORDER + 6:
            return None
        prof = cv2.remap(
            image, px.astype(np.float32), py.astype(np.float32), cv2.INTER_LINEAR
        ).astype(np.float32)
        d = 2  # ±1 full pixel
        mag = np.zeros(px.shape, np.float32)
        mag[:, d:-d] = np.linalg.norm(prof[:, 2 * d :] - prof[:, : -2 * d], axis=2)
        # the coarse pass's outline weight (dish inside, floor outside) carried over, so
        # the fine peak is the same edge, not a stronger bar or print edge beside it
        wc = np.repeat(weight, m, axis=0)  # fine ray j weighed as coarse ray j // m
        fi = (rr - np.repeat(start, m)[:, None]) / step
        fi = np.clip(fi, 0, weight.shape[1] - 1.001)
        i0 = fi.astype(np.int64)
        t = (fi - i0).astype(np.float32)
        rows2 = np.arange(wc.shape[0])[:, None]
        mag *= wc[rows2, i0] * (1 - t) + wc[rows2, i0 + 1] * t
        prior = np.exp(-0.5 * (k / (0.5 * s)) ** 2).astype(np.float32)
        j = np.clip(np.argmax(mag * prior[None], axis=1), d + 1, k.size - d - 2)
        rows = np.arange(mag.shape[0])
        lo, md, hi = mag[rows, j - 1], mag[rows, j], mag[rows, j + 1]
        den = lo - 2 * md + hi
        delta = np.where(den < -1e-6, 0.5 * (lo - hi) / np.where(den < -1e-6, den, -1.0), 0.0)
        r = r_c + k[0] + (j + np.clip(delta, -0.5, 0.5)) * 0.5
        ok &= md > 0.2 * self.cfg.noise_floor  # weighted: the floor's own edges weigh 0.1
        fit = self._fit(r, ok.astype(np.float64), rays.basis, (max(2.0, s), max(1.5, s / 2), 1.5))
        return None if fit is None else fit[0]
