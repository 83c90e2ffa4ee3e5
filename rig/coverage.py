"""Coverage, one vocabulary: four figures, each named for what it measures.

* **path coverage**: the fraction of cells (``path_cell_mm`` squares) of the area the
  dish centre can reach that the dish centre passed over.
* **view coverage**: the fraction of reachable field-of-view cells holding at least
  one kept pair's grasp point.
* **height×tilt coverage**: the fraction of (camera-height band × tilt bin) bins
  holding at least one kept pair.
* **dataset coverage**, the definition of complete: the fraction of bins
  (reachable field-of-view cell × camera-height band × tilt bin) holding at least
  ``k`` kept pairs.

A field-of-view cell counts in a height band when the dish centre can put the grasp
point on the cell's centre at every camera height of the band: the area the dish
centre can reach (`rig.robots.coverage.sweep_area`), at the grasp point's height,
projected through the camera intrinsics at the band's highest camera (where that
area looks smallest). The arena origin is under the optical axis (rig.config.ArenaConfig).

Everything here is pure: a `CoverageSpec` (written to the session's `rig.coverage`
metadata record) and samples (grasp pixel, camera height, tilt) in, figures out.
`rig sweep` feeds it samples estimated from its own pose, `rig inspect` the same
estimate from the recorded states, `rig annotate` the grasp points it labelled.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rig.config import Dish, RigConfig


@dataclass(frozen=True)
class CoverageSpec:
    """The bins and `k`. Lengths in mm, pixels at the session's resolution."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    reach: tuple[float, float, float, float]  # x0, y0, x1, y1: where the dish centre goes
    grasp_z_mm: float  # the grasp point's height above the platform, untilted
    height_edges_mm: tuple[float, ...]  # camera-height band edges, ascending
    tilt_edges_deg: tuple[float, ...]  # tilt-magnitude bin edges, ascending from 0
    cells_x: int = 16
    cells_y: int = 9
    k: int = 3
    path_cell_mm: float = 40.0
    dedup_px: float = 8.0  # the dedup threshold the sweep's estimate expects annotate to use

    def __post_init__(self) -> None:
        if len(self.height_edges_mm) < 2 or len(self.tilt_edges_deg) < 2:
            raise ValueError("a coverage spec needs at least one height band and one tilt bin")
        if self.k < 1 or self.cells_x < 1 or self.cells_y < 1:
            raise ValueError("coverage k, cells_x and cells_y must be >= 1")

    @property
    def bands(self) -> int:
        return len(self.height_edges_mm) - 1

    @property
    def tilts(self) -> int:
        return len(self.tilt_edges_deg) - 1

    def band_of(self, camera_height_mm: float) -> int:
        return _bin(self.height_edges_mm, camera_height_mm)

    def tilt_of(self, tilt_deg: float) -> int:
        return _bin(self.tilt_edges_deg, abs(tilt_deg))

    def cell_of(self, u: float, v: float) -> tuple[int, int] | None:
        if not (0 <= u < self.width and 0 <= v < self.height):
            return None
        return int(v * self.cells_y / self.height), int(u * self.cells_x / self.width)

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        return (col + 0.5) * self.width / self.cells_x, (row + 0.5) * self.height / self.cells_y

    def pixel(self, x_mm: float, y_mm: float, camera_height_mm: float) -> tuple[float, float]:
        """Where the grasp point of a dish centred at (x, y) appears (untilted)."""
        d = max(1.0, camera_height_mm - self.grasp_z_mm)
        return self.cx + self.fx * x_mm / d, self.cy + self.fy * y_mm / d

    def position(self, u: float, v: float, camera_height_mm: float) -> tuple[float, float]:
        """The dish centre that puts the grasp point on pixel (u, v)."""
        d = max(1.0, camera_height_mm - self.grasp_z_mm)
        return (u - self.cx) * d / self.fx, (v - self.cy) * d / self.fy

    def reachable(self) -> np.ndarray:
        """bool (bands, cells_y, cells_x): the field-of-view cells that count per band."""
        x0, y0, x1, y1 = self.reach
        out = np.zeros((self.bands, self.cells_y, self.cells_x), bool)
        for b in range(self.bands):
            h = self.height_edges_mm[b + 1]
            for r in range(self.cells_y):
                for c in range(self.cells_x):
                    x, y = self.position(*self.cell_centre(r, c), h)
                    out[b, r, c] = x0 - 1e-6 <= x <= x1 + 1e-6 and y0 - 1e-6 <= y <= y1 + 1e-6
        return out

    def describe(self) -> str:
        n = int(self.reachable().sum()) * self.tilts
        return (
            f"{n} bins = reachable cells of {self.cells_x}x{self.cells_y} over "
            f"{self.bands} camera-height bands x {self.tilts} tilt bins, k = {self.k}"
        )

    # --- the session's `rig.coverage` metadata record ----------------------------------------

    def to_metadata(self) -> dict[str, str]:
        return {
            "definition": "dataset coverage = fraction of bins (reachable field-of-view cell x "
            "camera-height band x tilt bin) holding at least k kept pairs",
            "k": str(self.k),
            "cells_x": str(self.cells_x),
            "cells_y": str(self.cells_y),
            "height_edges_mm": ",".join(f"{h:g}" for h in self.height_edges_mm),
            "tilt_edges_deg": ",".join(f"{t:g}" for t in self.tilt_edges_deg),
            "reach_mm": ",".join(f"{r:g}" for r in self.reach),
            "grasp_z_mm": f"{self.grasp_z_mm:g}",
            "path_cell_mm": f"{self.path_cell_mm:g}",
            "dedup_px": f"{self.dedup_px:g}",
            "width": str(self.width),
            "height": str(self.height),
            "fx": f"{self.fx!r}",
            "fy": f"{self.fy!r}",
            "cx": f"{self.cx!r}",
            "cy": f"{self.cy!r}",
        }

    @staticmethod
    def from_metadata(rec: Mapping[str, object]) -> CoverageSpec:
        """Raises ValueError naming the key that is missing or malformed."""

        def get(key: str) -> str:
            if key not in rec:
                raise ValueError(f"rig.coverage metadata: missing {key!r}")
            return str(rec[key])

        def nums(key: str) -> tuple[float, ...]:
            try:
                return tuple(float(x) for x in get(key).split(","))
            except ValueError:
                raise ValueError(
                    f"rig.coverage metadata: {key!r} is not a list of numbers"
                ) from None

        try:
            reach = nums("reach_mm")
            if len(reach) != 4:
                raise ValueError("rig.coverage metadata: 'reach_mm' needs x0,y0,x1,y1")
            return CoverageSpec(
                width=int(get("width")),
                height=int(get("height")),
                fx=float(get("fx")),
                fy=float(get("fy")),
                cx=float(get("cx")),
                cy=float(get("cy")),
                reach=(reach[0], reach[1], reach[2], reach[3]),
                grasp_z_mm=float(get("grasp_z_mm")),
                height_edges_mm=nums("height_edges_mm"),
                tilt_edges_deg=nums("tilt_edges_deg"),
                cells_x=int(get("cells_x")),
                cells_y=int(get("cells_y")),
                k=int(get("k")),
                path_cell_mm=float(get("path_cell_mm")),
                dedup_px=float(rec.get("dedup_px", 8.0)),  # type: ignore[arg-type]
            )
        except ValueError as e:
            if str(e).startswith("rig.coverage"):
                raise
            raise ValueError(f"rig.coverage metadata: {e}") from None


def _bin(edges: tuple[float, ...], x: float) -> int:
    """Index of the bin holding x; values beyond the ends go to the end bins."""
    i = int(np.searchsorted(np.asarray(edges[1:-1]), x, side="right"))
    return min(max(i, 0), len(edges) - 2)


@dataclass(frozen=True)
class Sample:
    """One kept pair as coverage sees it."""

    u: float
    v: float
    camera_height_mm: float
    tilt_deg: float


@dataclass(frozen=True)
class Figures:
    """The four figures of one session (fractions 0..1)."""

    dataset: float
    bins_full: int
    bins: int
    k: int
    view: float
    height_tilt: float
    path: float | None
    pairs: int  # samples counted
    missing: tuple[str, ...]  # the emptiest bins' descriptions, at most a few

    def as_dict(self) -> dict[str, object]:
        return {
            "dataset_coverage": round(self.dataset, 4),
            "bins_full": self.bins_full,
            "bins": self.bins,
            "k": self.k,
            "view_coverage": round(self.view, 4),
            "height_tilt_coverage": round(self.height_tilt, 4),
            "path_coverage": round(self.path, 4) if self.path is not None else None,
            "pairs_counted": self.pairs,
            "missing": list(self.missing),
        }


class CoverageCount:
    """Kept pairs per bin, filled one sample at a time (the sweep) or all at once."""

    def __init__(self, spec: CoverageSpec) -> None:
        self.spec = spec
        self.mask = spec.reachable()  # (bands, rows, cols)
        self.counts = np.zeros((spec.bands, spec.tilts, spec.cells_y, spec.cells_x), np.int64)
        self.n = 0
        self.full = 0
        self.bins = int(self.mask.sum()) * spec.tilts
        self.path = PathCount(spec)

    def index(self, s: Sample) -> tuple[int, int, int, int] | None:
        cell = self.spec.cell_of(s.u, s.v)
        if cell is None:
            return None
        b = self.spec.band_of(s.camera_height_mm)
        return b, self.spec.tilt_of(s.tilt_deg), cell[0], cell[1]

    def add(self, s: Sample) -> tuple[int, int, int, int] | None:
        """Count one kept pair; returns its bin (None outside the image)."""
        self.n += 1
        i = self.index(s)
        if i is None:
            return None
        self.counts[i] += 1
        if self.mask[i[0], i[2], i[3]] and self.counts[i] == self.spec.k:
            self.full += 1
        return i

    def need(self) -> np.ndarray:
        """Pairs each bin still needs (0 where full or unreachable): bands, tilts, rows, cols."""
        m = np.broadcast_to(self.mask[:, None], self.counts.shape)
        return np.where(m, np.clip(self.spec.k - self.counts, 0, None), 0)

    @property
    def dataset(self) -> float:
        return self.full / self.bins if self.bins else 0.0

    def figures(self, n_missing: int = 3) -> Figures:
        spec = self.spec
        seen_cells = (self.counts.sum(axis=1) > 0) & self.mask  # (bands, rows, cols)
        reach_any = self.mask.any(axis=0)
        view = float((seen_cells.any(axis=0) & reach_any).sum()) / max(1, int(reach_any.sum()))
        ht = self.counts.sum(axis=(2, 3)) > 0
        return Figures(
            dataset=self.dataset,
            bins_full=self.full,
            bins=self.bins,
            k=spec.k,
            view=view,
            height_tilt=float(ht.mean()),
            path=self.path.fraction if self.path.visits else None,  # unknown reach: None
            pairs=self.n,
            missing=tuple(self.missing(n_missing)),
        )

    def missing(self, n: int = 3) -> list[str]:
        """What is still missing, summed per (band, tilt bin), most missing first."""
        need = self.need()
        out: list[tuple[int, str]] = []
        hs, ts = self.spec.height_edges_mm, self.spec.tilt_edges_deg
        for b in range(self.spec.bands):
            for t in range(self.spec.tilts):
                lack = need[b, t]
                cells = int((lack > 0).sum())
                if cells:
                    out.append(
                        (
                            int(lack.sum()),
                            f"{cells} cells at camera {hs[b]:.0f}-{hs[b + 1]:.0f} mm, tilt "
                            f"{ts[t]:g}-{ts[t + 1]:g} deg ({int(lack.sum())} pairs short)",
                        )
                    )
        out.sort(key=lambda x: -x[0])
        return [s for _, s in out[:n]]


class PathCount:
    """Path coverage: cells of the reachable area the dish centre passed over."""

    def __init__(self, spec: CoverageSpec) -> None:
        x0, y0, x1, y1 = spec.reach
        self.x0, self.y0, self.cell = x0, y0, spec.path_cell_mm
        self.nx = max(1, math.ceil((x1 - x0) / self.cell - 1e-9))
        self.ny = max(1, math.ceil((y1 - y0) / self.cell - 1e-9))
        # a spec without a known reach (a session without rig.coverage) has no path cells
        self.known = self.nx * self.ny <= 1_000_000
        self.seen = np.zeros((self.ny, self.nx) if self.known else (1, 1), bool)
        self.visits = 0

    def visit(self, x_mm: float, y_mm: float) -> None:
        if not self.known:
            return
        i = min(self.nx - 1, max(0, int((x_mm - self.x0) // self.cell)))
        j = min(self.ny - 1, max(0, int((y_mm - self.y0) // self.cell)))
        self.seen[j, i] = True
        self.visits += 1

    @property
    def fraction(self) -> float:
        return float(self.seen.mean())


@dataclass(frozen=True)
class UniqueRule:
    """The sweep's stand-in for `rig annotate`'s dedup (rig.annotate.dedup): a pair is
    new when a marker moved ``px - margin_px`` pixels from the last new pair, the
    camera height changed by ``height_mm`` or the tilt vector by ``tilt_deg``.
    Markers on a ring of ``ring_px`` turn with the robot's heading."""

    px: float = 8.0
    margin_px: float = 0.5
    height_mm: float = 10.0
    tilt_deg: float = 2.0


@dataclass
class PoseSample:
    """What the sweep knows of a pair: its dish centre, heading, camera and tilt."""

    x_mm: float
    y_mm: float
    heading_rad: float
    camera_height_mm: float
    tilt_deg: float
    tilt_direction_deg: float


@dataclass
class SweepEstimate:
    """The sweep's own count of kept pairs per bin: pose → grasp pixel through the
    spec's projection, the frame-locked light schedule for which frames pair (a
    white frame next to a UV frame, each frame in one pair at most), and
    `UniqueRule` for which pairs are kept."""

    spec: CoverageSpec
    ring_mm: float = 0.0  # radius of the outermost markers on the dish (0: grasp point only)
    rule: UniqueRule = field(default_factory=UniqueRule)
    count: CoverageCount = field(init=False)
    pairs: int = 0
    unique: int = 0
    _prev: tuple[str, PoseSample] | None = field(default=None, init=False)
    _last: PoseSample | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.count = CoverageCount(self.spec)
        self.rule = replace(self.rule, px=self.spec.dedup_px)

    def frame(self, label: str, p: PoseSample) -> bool:
        """One frame; returns True when it completed a kept (unique) pair."""
        self.count.path.visit(p.x_mm, p.y_mm)
        prev = self._prev
        if prev is not None and {prev[0], label} == {"white", "uv"}:
            self._prev = None
            self.pairs += 1
            white = p if label == "white" else prev[1]
            if self._is_new(white):
                self._last = white
                self.unique += 1
                u, v = self.spec.pixel(white.x_mm, white.y_mm, white.camera_height_mm)
                self.count.add(Sample(u, v, white.camera_height_mm, white.tilt_deg))
                return True
            return False
        self._prev = (label, p)
        return False

    def _is_new(self, p: PoseSample) -> bool:
        k = self._last
        if k is None:
            return True
        r = self.rule
        pa = self.spec.pixel(p.x_mm, p.y_mm, p.camera_height_mm)
        pb = self.spec.pixel(k.x_mm, k.y_mm, k.camera_height_mm)
        dturn = abs(math.remainder(p.heading_rad - k.heading_rad, 2 * math.pi))
        # the ring as large as it looks from the higher of the two cameras: a turn moves
        # its markers by less there (dedup compares marker by marker)
        h = max(p.camera_height_mm, k.camera_height_mm)
        ring_px = self.spec.fx * self.ring_mm / max(1.0, h - self.spec.grasp_z_mm)
        moved = math.hypot(pa[0] - pb[0], pa[1] - pb[1]) + 2 * ring_px * math.sin(dturn / 2)
        if moved >= r.px - r.margin_px:
            return True
        if abs(p.camera_height_mm - k.camera_height_mm) >= r.height_mm:
            return True
        return _tilt_distance(p, k) >= r.tilt_deg


def _tilt_distance(a: PoseSample, b: PoseSample) -> float:
    ax, ay = _tilt_vec(a.tilt_deg, a.tilt_direction_deg)
    bx, by = _tilt_vec(b.tilt_deg, b.tilt_direction_deg)
    return math.hypot(ax - bx, ay - by)


def _tilt_vec(tau: float, phi_deg: float) -> tuple[float, float]:
    a = math.radians(phi_deg)
    return tau * math.cos(a), tau * math.sin(a)


def figures(spec: CoverageSpec, samples: Iterable[Sample]) -> Figures:
    """The figures of a set of kept pairs (no path coverage: that needs the path)."""
    c = CoverageCount(spec)
    for s in samples:
        c.add(s)
    return c.figures()


def percent(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def summary_line(f: Figures) -> str:
    """The one line all three commands print, with the same names."""
    path = f"  path coverage {percent(f.path)}" if f.path is not None else ""
    return (
        f"dataset coverage {percent(f.dataset)} ({f.bins_full}/{f.bins} bins with >= {f.k} "
        f"kept pairs)  view coverage {percent(f.view)}  height×tilt coverage "
        f"{percent(f.height_tilt)}{path}"
    )


def spec_from_config(
    cfg: RigConfig, dish: Dish, robot_kind: str, tilt: bool, width: int | None = None
) -> CoverageSpec:
    """The bins of a sweep with this config, dish and robot (tilt: the platform is used).
    `width` rescales to another image width (the intrinsics scale with it)."""
    from rig.robots.coverage import sweep_area
    from rig.robots.kinematics import BODY_RADIUS_MM
    from rig.robots.select import dish_top_mm

    cam, cv, g, a = cfg.camera, cfg.coverage, cfg.guide, cfg.arena
    intr = cam.intrinsics()
    s = 1.0 if width is None else width / cam.width
    area = sweep_area(a.width_mm, a.depth_mm, a.guard_mm, BODY_RADIUS_MM[robot_kind])
    h_lo, h_hi = g.height_at_zero_mm + g.sweep_min_mm, g.height_at_zero_mm + g.sweep_max_mm
    bands = cv.height_bands if h_hi > h_lo else 1
    t_max = cfg.tilt.sweep_max_deg if (tilt and cfg.tilt is not None) else 0.0
    tilts = cv.tilt_bins if t_max > 0 else 1
    return CoverageSpec(
        width=round(cam.width * s),
        height=round(cam.height * s),
        fx=intr.fx * s,
        fy=intr.fy * s,
        cx=intr.cx * s,
        cy=intr.cy * s,
        reach=(area.x0, area.y0, area.x1, area.y1),
        grasp_z_mm=dish_top_mm(dish, robot_kind, tilt),
        height_edges_mm=tuple(float(h) for h in np.linspace(h_lo, h_hi, bands + 1)),
        tilt_edges_deg=tuple(float(t) for t in np.linspace(0.0, t_max, tilts + 1)),
        cells_x=cv.cells_x,
        cells_y=cv.rows(cam.width, cam.height),
        k=cv.k,
        path_cell_mm=cv.path_cell_mm,
        dedup_px=cv.dedup_px * s,
    )


def spec_from_session(
    meta: Mapping[str, Mapping[str, str]], width: int, height: int
) -> tuple[CoverageSpec, str | None]:
    """The spec a session was recorded with (its `rig.coverage` record), rescaled to
    the image size seen; for sessions without one, a stand-in where every
    field-of-view cell counts, in one camera-height band and one tilt bin, and a note
    saying so."""
    rec = meta.get("rig.coverage")
    if rec:
        try:
            spec = CoverageSpec.from_metadata(rec)
            if spec.width != width:
                s = width / spec.width
                spec = replace(
                    spec,
                    width=width,
                    height=height,
                    fx=spec.fx * s,
                    fy=spec.fy * s,
                    cx=spec.cx * s,
                    cy=spec.cy * s,
                )
            return spec, None
        except ValueError as e:
            note = f"{e}; coverage counts every field-of-view cell"
    else:
        note = "no rig.coverage metadata: coverage counts every field-of-view cell, one band"
    cam = meta.get("rig.camera", {})
    fx = float(cam.get("fx", width))
    big = 1e9
    return (
        CoverageSpec(
            width=width,
            height=height,
            fx=fx,
            fy=float(cam.get("fy", fx)),
            cx=float(cam.get("cx", (width - 1) / 2)),
            cy=float(cam.get("cy", (height - 1) / 2)),
            reach=(-big, -big, big, big),
            grasp_z_mm=0.0,
            height_edges_mm=(0.0, big),
            tilt_edges_deg=(0.0, 90.0),
            cells_x=16,
            cells_y=max(1, round(16 * height / width)),
        ),
        note,
    )
