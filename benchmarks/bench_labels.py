"""Label figures per dish x background x nuisance, on photo-based sessions and on the
simulated rig: recall, grasp error median/p99/max, labels on hidden ink, tight-box
IoU p1/median, each against the targets of issue 8.

    .venv/bin/python benchmarks/bench_labels.py            # the whole grid (60 rows)
    .venv/bin/python benchmarks/bench_labels.py --quick    # fewer frames per row
    .venv/bin/python benchmarks/bench_labels.py --only dark-red --only "sim rice"
    .venv/bin/python benchmarks/bench_labels.py --only "sim rice" --dump /tmp/missed
                                   # each missed marker's frames as PNGs, by stage
    .venv/bin/python benchmarks/bench_labels.py --crops    # properties 1 and 3 on crops
    .venv/bin/python benchmarks/bench_labels.py --boxes --compare --sim-frames 500
                                   # tight boxes: every catalog dish x green/black/rack

Photo rows: sessions from tests/photorig (scikit-image's bundled photographs,
written with the mcap library from docs/session-format.md), read back here with
the mcap library. Sim rows: `rig sweep --sim`. Every UV frame is paired with the
white frame before it and goes through rig.annotate.tasks.process_pair, the
detection stage of `rig annotate`, with the white frame's /track/dish fix where the
session has one (sim sessions; photo sessions have none), as the pipeline passes it:
the UV frame's grasp point against the UV frame's truth. Frames whose truth says
`mixed` are left out (the pairing stage drops them). Sim rows are also annotated
whole by `rig annotate`'s pipeline, and `label med/p99` is its label (carried to the
white frame's time by motion compensation) against the white frame's truth: what a
dataset gets. The whole grid is 60 rows, about an hour on a loaded machine: --only
picks rows.
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_annotate import run, sweep  # noqa: E402  (the benchmarks' sim sweep and annotate)

from rig.annotate import tasks  # noqa: E402
from rig.annotate.boxes import iou, rim_radius_range  # noqa: E402
from rig.annotate.dispatch import DISH_SPAN_MM  # noqa: E402
from rig.annotate.frame_image import FrameImage  # noqa: E402
from rig.annotate.keypoints import K_NINE, RingScale  # noqa: E402
from rig.annotate.markers import (  # noqa: E402
    DEFAULT_MARKER_RADIUS_MM,
    ColourModel,
    MarkerLimits,
    coarse_factor,
    detect_markers,
    pyramid,
    second_look,
    seeds,
)
from rig.annotate.source import _track_fix  # noqa: E402  (the pipeline's own reading)
from tests.photorig import Scene, write_session  # noqa: E402
from tests.photorig.crops import SURFACES, Crop, render, render_float  # noqa: E402
from tests.simrig import sim_config  # noqa: E402

TARGETS = {"recall": 0.99, "median": 0.3, "p99": 1.5, "hidden": 0, "iou_p1": 0.9}


def read(path: Path) -> tuple[dict[str, dict[str, str]], dict[int, dict[str, Any]]]:
    meta: dict[str, dict[str, str]] = {}
    frames: dict[int, dict[str, Any]] = {}
    with open(path, "rb") as fh:
        r = make_reader(fh)
        for m in r.iter_metadata():
            meta[m.name] = dict(m.metadata)
        for _, ch, msg in r.iter_messages(
            topics=["/camera/image", "/camera/frame", "/sim/truth", "/guide/state", "/track/dish"]
        ):
            d = json.loads(msg.data)
            seq = d.get("seq")
            if ch.topic == "/guide/state":
                frames.setdefault(-1, {})["h"] = d.get("camera_height_mm")
                frames[-1].setdefault("first", d.get("camera_height_mm"))
                continue
            f = frames.setdefault(int(seq), {})
            if ch.topic == "/track/dish":  # the sweep's own fix of the dish in a white frame
                f["track"] = _track_fix(d)
            elif ch.topic == "/camera/image":
                f["jpeg"] = base64.b64decode(d["data"])
            elif ch.topic == "/camera/frame":
                f["meta"] = d
            else:
                f["truth"] = d
            if ch.topic == "/camera/frame":
                f["h"] = frames.get(-1, {}).get("h")
    first_h = frames.pop(-1, {}).get("first")
    for f in frames.values():  # frames before the first guide state: the guide's first height
        if f.get("h") is None:
            f["h"] = first_h
    return meta, frames


def jobs(
    meta: dict[str, dict[str, str]], frames: dict[int, dict[str, Any]]
) -> list[tuple[int, int, tasks.PairJob]]:
    cam, dish = meta["rig.camera"], meta["rig.dish"]
    W, H, fx = int(cam["width"]), int(cam["height"]), float(cam["fx"])
    ink = tuple(int(float(x)) for x in dish["ink_rgb"].split(","))
    colour = ColourModel.from_catalog(ink)
    layout = dish.get("keypoints", "grasp")
    d_mm = float(dish["diameter_mm"])
    d_h_mm = float(dish.get("height_mm") or 0.0)
    out = []
    for seq in sorted(frames):
        f = frames[seq]
        if f.get("meta", {}).get("light") != "uv" or (seq - 1) not in frames:
            continue
        w = frames[seq - 1]
        if w.get("meta", {}).get("light") != "white":
            continue
        h = float(w.get("h") or 500.0)
        near, far = fx / max(50.0, h - DISH_SPAN_MM), fx / max(50.0, h)
        lo = MarkerLimits.for_scale(far, DEFAULT_MARKER_RADIUS_MM)
        hi = MarkerLimits.for_scale(near, DEFAULT_MARKER_RADIUS_MM)
        lim = MarkerLimits(
            lo.min_area * 0.5, hi.max_area, (lo.expected_area + hi.expected_area) / 2
        )
        ring = None
        if layout == "nine":
            top = float(dish.get("top_diameter_mm") or 0) or d_mm * 0.45
            pick = float(dish.get("pick_rim_diameter_mm") or 0) or top * 0.7
            ring = RingScale.from_dish(pick / 2, d_mm / 2, fx, h)
        job = tasks.PairJob(
            uv_b64=base64.b64encode(f["jpeg"]),
            white_b64=base64.b64encode(w["jpeg"]),
            width=W,
            height=H,
            colour=colour,
            limits=lim,
            layout=layout,
            k=K_NINE if layout == "nine" else 1,
            tight=True,
            dish_radius_px=d_mm / 2 * fx / h,
            ring_scale=ring,
            track=w.get("track"),  # as `rig annotate` passes it: where no seed finds the dish
            rim_radius_px=rim_radius_range(d_mm, fx, h, max(0.0, DISH_SPAN_MM - d_h_mm)),
        )
        out.append((seq - 1, seq, job))
    return out


def stage_missed(job: tasks.PairJob, r: tasks.PairOutput, grasp: list[float]) -> str:
    """Which stage lost a visible marker: no seed near it (the coarse search), no dish
    silhouette around it (the white frame's outline), or no marker in the silhouette."""
    fu = tasks.uv_scale(job.width)
    uv = FrameImage(job.uv_b64, job.width, job.height).reduced(fu)
    if uv is None:
        return "undecodable"
    f = coarse_factor(job.width) // fu or 1
    levels = pyramid(uv, 3)
    lvl = min(len(levels) - 1, {1: 0, 2: 1, 4: 2, 8: 3}[f])
    fc = fu * (1 << lvl)
    r_seed = max(0.7, job.limits.radius() / fc)
    found = seeds(levels[lvl], job.colour, r_seed)
    if lvl > 0:  # the pipeline's second look where the coarse seeds find no dish
        found += second_look(levels[lvl], job.colour, r_seed, levels[lvl - 1])
    near = [z for x, y, z in found if math.hypot(fc * x - grasp[0], fc * y - grasp[1]) <= 3 * fc]
    if not near:
        return "no seed"
    if r.silhouette is None or not r.silhouette.contains(grasp[0], grasp[1]):
        return "no silhouette"
    return "no marker"


def dump_miss(out: Path, seq: int, job: tasks.PairJob, grasp: list[float], why: str) -> None:
    """The UV and white frames around a missed marker (4x, nearest) as PNGs."""
    out.mkdir(parents=True, exist_ok=True)
    x, y, k = int(round(grasp[0])), int(round(grasp[1])), 48
    for name, b64 in (("uv", job.uv_b64), ("white", job.white_b64)):
        img = FrameImage(b64, job.width, job.height).reduced(1)
        if img is None:
            continue
        crop = img[max(0, y - k) : y + k + 1, max(0, x - k) : x + k + 1]
        big = cv2.resize(crop, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(out / f"{seq:06d}_{why.replace(' ', '-')}_{name}.png"), big)


def evaluate(path: Path, dump: Path | None = None) -> dict[str, Any]:
    """The row's figures; `dump`: write each missed marker's frames there, and count
    the misses by the stage that lost them."""
    meta, frames = read(path)
    lost_at: dict[str, int] = {}
    errs: list[float] = []
    ious: list[float] = []
    visible = found = hidden = hidden_labels = mixed = 0
    t0 = time.perf_counter()
    js = jobs(meta, frames)
    for ws, us, job in js:
        tu, tw = frames[us].get("truth") or {}, frames[ws].get("truth") or {}
        if tu.get("light") != "uv" or tw.get("light") != "white":
            mixed += 1
            continue
        r = tasks.process_pair(job)
        g = r.keypoints.grasp if r.keypoints is not None else None
        tg = tu.get("grasp_px")
        if tg is None:
            hidden += 1
            hidden_labels += g is not None
            continue
        visible += 1
        if g is None and dump is not None:
            why = stage_missed(job, r, tg)
            lost_at[why] = lost_at.get(why, 0) + 1
            dump_miss(dump, us, job, tg, why)
        if g is not None:
            found += 1
            errs.append(math.hypot(g[0] - tg[0], g[1] - tg[1]))
            if r.tight is not None and r.tight.box is not None and tw.get("box_px"):
                ious.append(iou(r.tight.box, tw["box_px"]))
    dt = time.perf_counter() - t0
    # clean UV frames (truth) that the recorded light label calls something else: the
    # pairing stage never sees them (the light check's loss, not the detector's)
    lost = sum(
        1
        for f in frames.values()
        if (f.get("truth") or {}).get("light") == "uv" and f.get("meta", {}).get("light") != "uv"
    )
    e = np.array(errs) if errs else np.array([np.nan])
    b = np.array(ious) if ious else np.array([np.nan])
    return {
        "pairs": len(js),
        "mixed_skipped": mixed,
        "uv_lost": lost,
        "visible": visible,
        "recall": found / visible if visible else float("nan"),
        "median": float(np.median(e)),
        "p99": float(np.percentile(e, 99)),
        "max": float(np.max(e)),
        "hidden": hidden,
        "hidden_labels": hidden_labels,
        "iou_p1": float(np.percentile(b, 1)),
        "iou_median": float(np.median(b)),
        "ms_per_pair": 1000 * dt / max(1, len(js)),
        "missed_at": lost_at,
    }


def misses(r: dict[str, Any]) -> list[str]:
    out = []
    if not r["recall"] >= TARGETS["recall"]:
        out.append("recall")
    if not r["median"] <= TARGETS["median"]:
        out.append("median")
    if not r["p99"] <= TARGETS["p99"]:
        out.append("p99")
    if r.get("label_median") is not None and not r["label_median"] <= TARGETS["median"]:
        out.append("label median")
    if r.get("label_p99") is not None and not r["label_p99"] <= TARGETS["p99"]:
        out.append("label p99")
    if r["hidden_labels"] > TARGETS["hidden"]:
        out.append("hidden")
    if not r["iou_p1"] >= TARGETS["iou_p1"]:
        out.append("iou")
    if r["uv_lost"]:
        out.append("light check")
    return out


NUISANCES: dict[str, dict[str, Any]] = {
    "clean s0 q95": {"noise_sigma": 0.0, "jpeg_quality": 95},
    "s1 q90": {"noise_sigma": 1.0, "jpeg_quality": 90},
    "s4 q70": {"noise_sigma": 4.0, "jpeg_quality": 70},
    "halo s1 q90": {"halo": True},
    "glare haze q60": {"glare_spots": 4, "haze": 0.35, "jpeg_quality": 60},
    "blur mixed q80": {"motion_blur": True, "mixed_fraction": 0.1, "jpeg_quality": 80},
    "gain 1.33": {"gain": 1.33},
    "gain 0.75 dim ink": {"gain": 0.75, "ink_glow": 0.5},
    "tilt 25": {"tilt_deg": 25.0},
}
PHOTO_GRID = [
    ("dark-red", "felt"),
    ("red", "black"),
    ("cup", "clutter"),
    ("brass", "rack"),
    ("wood", "felt"),
    ("gravel", "clutter"),
]
SIM_GRID = [
    ("sauce-dish", "green", {}),
    ("soup-bowl", "green", {"noise_sigma": 2.0, "motion_blur": True}),
    ("soup-bowl", "black", {}),
    ("soup-bowl", "rack", {}),
    ("dinner-plate", "rack", {"fog": 0.6}),
    ("rice-bowl", "green", {"glare_spots": 4}),
]


def sim_session(work: Path, dish: str, bg: str, sim: dict[str, Any], frames: int) -> Path:
    d = work / f"sim_{dish}_{bg}_{len(sim)}"
    base = {"noise_sigma": 0.0, "fog": 0.0, "glare_spots": 0, "motion_blur": False, "seed": 11}
    cfg = sim_config(
        d,
        1280,
        720,
        {
            "sim": {**base, "background": bg, "hide_ink_fraction": 0.2, **sim},
            "camera": {},
            "guide": {},
        },
    )
    return sweep(cfg, dish, frames, d / "session.mcap")[0]


BOX_BACKGROUNDS = ("green", "black", "rack")


def box_rows(work: Path, frames: int, only: list[str], compare: bool) -> None:
    """Tight-box figures per catalog dish x background on the simulated rig, tilt on
    (examples/sim.toml tilts the platform), against /sim/truth: n, IoU p1, median, how
    many below 0.9 and 0.8, and the box stage's own time per pair (tight_box alone).
    compare: also the previous box (edge circle and colour region, without the outline)
    on the same sessions."""
    import tomllib

    from rig.annotate import boxes

    dishes = [d["name"] for d in tomllib.loads((ROOT / "examples/dishes.toml").read_text())["dish"]]
    spent = [0.0, 0]
    inner = tasks.tight_box

    def timed(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            spent[0] += time.perf_counter() - t
            spent[1] += 1

    print(
        f"{'box row':34s} {'n':>4s} {'IoUp1':>6s} {'IoUmd':>6s} {'<0.9':>5s} {'<0.8':>5s} "
        f"{'ms/box':>7s}  target: >= 99 % at 0.9, none below 0.8"
    )
    variants = [("outline", boxes._outline_box)]
    if compare:
        variants.append(("previous", lambda *a, **k: None))
    tasks.tight_box = timed  # type: ignore[assignment]
    try:
        for dish in dishes:
            for bg in BOX_BACKGROUNDS:
                name = f"sim {dish}/{bg}/tilt"
                if only and not any(o in name for o in only):
                    continue
                path = sim_session(work, dish, bg, {"noise_sigma": 2.0}, frames)
                meta, fr = read(path)
                js = jobs(meta, fr)
                for vname, fn in variants:
                    boxes._outline_box = fn  # type: ignore[assignment]
                    spent[:] = [0.0, 0]
                    ious = []
                    for ws, us, job in js:
                        tu, tw = fr[us].get("truth") or {}, fr[ws].get("truth") or {}
                        if tu.get("light") != "uv" or tw.get("light") != "white":
                            continue
                        r = tasks.process_pair(job)
                        if r.tight is not None and r.tight.box is not None and tw.get("box_px"):
                            ious.append(iou(r.tight.box, tw["box_px"]))
                    b = np.array(ious) if ious else np.array([np.nan])
                    ok = ious and (b < 0.9).sum() <= 0.01 * b.size and (b >= 0.8).all()
                    print(
                        f"{name + ' ' + vname:34s} {len(ious):>4d} {np.percentile(b, 1):>6.3f} "
                        f"{np.median(b):>6.3f} {(b < 0.9).sum():>5d} {(b < 0.8).sum():>5d} "
                        f"{1000 * spent[0] / max(1, spent[1]):>7.2f}  {'ok' if ok else 'MISS'}",
                        flush=True,
                    )
                boxes._outline_box = variants[0][1]  # type: ignore[assignment]
    finally:
        tasks.tight_box = inner  # type: ignore[assignment]


def _mark(ok: bool) -> str:
    return " " if ok else "x"


def row(name: str, r: dict[str, Any]) -> str:
    """One row of the grid; after each figure with a target, x when it misses it."""
    miss = misses(r)
    label = ""
    if r.get("label_median") is not None:
        label = (
            f"  label med {r['label_median']:.3f}{_mark('label median' not in miss)}"
            f" p99 {r['label_p99']:.2f}{_mark('label p99' not in miss)}"
        )
    return (
        f"{name:38s} {r['visible']:>4d} {r['recall']:>6.3f}{_mark('recall' not in miss)}"
        f"{r['median']:>6.3f}{_mark('median' not in miss)}{r['p99']:>6.2f}"
        f"{_mark('p99' not in miss)}{r['max']:>7.2f} {r['hidden_labels']:>3d}/{r['hidden']:<3d}"
        f"{_mark('hidden' not in miss)}{r['iou_p1']:>6.3f}{_mark('iou' not in miss)}"
        f"{r['iou_median']:>6.3f} {r['uv_lost']:>4d}{_mark('light check' not in miss)} "
        f"{'ok' if not miss else 'MISS ' + ','.join(miss)}{label}"
    )


CROP_DISHES = ("cup", "red", "dark-red", "brass", "wood", "gravel")
GREEN = ColourModel.from_catalog((90, 255, 120))


def crop_limits(radius: float) -> MarkerLimits:
    a = math.pi * radius * radius
    return MarkerLimits(0.08 * a, 12 * a + 8 * radius, a)


def nearest(found: list[Any], x: float, y: float, tol: float = 1.0) -> Any:
    ok = [m for m in found if math.hypot(m.x - x, m.y - y) <= tol]
    return ok[0] if ok else None


def _false_markers(surface: str, n: int, rng: np.random.Generator) -> int:
    """Markers found on n random crops of SURFACE without one (bare or taped ink)."""
    false = 0
    for _ in range(n):
        b = Crop(
            surface=surface,
            pick=int(rng.integers(0, 50)),
            radius=float(rng.uniform(2.0, 4.5)),
            tape=bool(rng.integers(0, 2)),
            marker=False,
            noise=float(rng.choice([0.0, 1.0, 4.0])),
            glare=float(rng.choice([0.0, 120.0, 250.0])),
            haze=float(rng.choice([0.0, 0.4])),
            jpeg=int(rng.choice([0, 60, 75, 95])),
        )
        false += bool(detect_markers(render(b)[0], GREEN, crop_limits(b.radius)))
    return false


def crops(n: int) -> None:
    """Properties 1 and 3 of issue 8 on real-photo crops (tests/photorig/crops.py), by
    surface: recall of markers 4-9 px across at 5-6x and 8-12x the local noise (noise
    sigma 0-4, with and without a halo), false markers on bare and taped crops (noise,
    glare, haze, JPEG 60-95), and the centroid's shift under a gain of x0.75..x1.33 and
    an offset of +-10 where nothing clips (the issue's bound: 0.05 px)."""
    rng = np.random.default_rng(8)
    print(
        f"{'surface':10s} {'rec 5x':>7s} {'rec 8x':>7s} {'false':>9s} {'on 5x':>7s}"
        "   (rec: within 1 px; on: within the marker's radius)"
    )
    shifts: list[float] = []
    for surface in CROP_DISHES:
        hits = {5: [0, 0], 8: [0, 0]}
        on5 = 0  # 5x markers found on the marker (centroid within its radius)
        for _ in range(n):
            for lo, hi, key in ((5.0, 6.0, 5), (8.0, 12.0, 8)):
                c = Crop(
                    surface=surface,
                    pick=int(rng.integers(0, 50)),
                    x=float(rng.uniform(36, 44)),
                    y=float(rng.uniform(36, 44)),
                    radius=float(rng.uniform(2.0, 4.5)),
                    contrast=float(rng.uniform(lo, hi)),
                    halo=bool(rng.integers(0, 2)),
                    noise=float(rng.choice([0.0, 1.0, 2.0, 4.0])),
                )
                img, _ = render(c)
                lim = crop_limits(c.radius)
                found = detect_markers(img, GREEN, lim)
                m = nearest(found, c.x, c.y)
                hits[key][0] += m is not None
                if key == 5:
                    on5 += nearest(found, c.x, c.y, max(1.0, c.radius)) is not None
                hits[key][1] += 1
                if key != 8 or m is None:
                    continue
                gain, off = float(rng.uniform(0.75, 1.33)), float(rng.uniform(-10, 10))
                f, _ = render_float(c)
                if (
                    min((f * gain + off).min(), f.min()) < 0.5
                    or max((f * gain + off).max(), f.max()) > 249
                ):
                    continue
                m2 = nearest(detect_markers(render(c, gain, off)[0], GREEN, lim), c.x, c.y)
                if m2 is not None:
                    shifts.append(math.hypot(m.x - m2.x, m.y - m2.y))
        print(
            f"{surface:10s} {hits[5][0] / hits[5][1]:7.3f} {hits[8][0] / hits[8][1]:7.3f}",
            end=" ",
        )
        false = _false_markers(surface, n, rng)
        print(f"{false:>4d}/{n:<4d} {on5 / n:7.3f}")
    for bg in (s for s in SURFACES if s not in CROP_DISHES):
        false = _false_markers(bg, n, rng)
        print(f"{bg:10s} {'-':>7s} {'-':>7s} {false:>4d}/{n:<4d}")
    a = np.array(shifts)
    print(
        f"\ncentroid shift under gain x0.75..x1.33 / offset +-10 (8-12x markers, n={a.size}): "
        f"median {np.median(a):.4f} p99 {np.percentile(a, 99):.4f} max {a.max():.4f} px, "
        f"{int((a > 0.05).sum())} over 0.05"
    )


def _dump_dir(root: Path | None, name: str) -> Path | None:
    if root is None:
        return None
    return root / "".join(c if c.isalnum() or c in "-." else "_" for c in name)


def _missed(r: dict[str, Any], dump: Path | None) -> str:
    if dump is None or not r["missed_at"]:
        return ""
    return "  missed at: " + ", ".join(f"{k} {v}" for k, v in sorted(r["missed_at"].items()))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=160, help="frames per photo session")
    ap.add_argument("--sim-frames", type=int, default=240, help="frames per sim session")
    ap.add_argument("--quick", action="store_true", help="60 photo / 120 sim frames")
    ap.add_argument(
        "--only",
        action="append",
        default=[],
        help="rows whose name contains this (repeat for several)",
    )
    ap.add_argument("--no-sim", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--dump",
        type=Path,
        default=None,
        help="write each missed marker's UV and white frames (PNG, 4x) under DIR/<row>, "
        "and print the misses by the stage that lost them",
    )
    ap.add_argument(
        "--crops", type=int, nargs="?", const=100, default=0, help="crop figures (N per cell)"
    )
    ap.add_argument(
        "--boxes",
        action="store_true",
        help="only the tight-box rows: every catalog dish x green/black/rack, tilt on",
    )
    ap.add_argument("--compare", action="store_true", help="--boxes: also the previous box")
    a = ap.parse_args()
    if a.crops:
        crops(a.crops)
        return
    if a.quick:
        a.frames, a.sim_frames = 60, 120
    work = Path(tempfile.mkdtemp(prefix="bench_labels_"))
    if a.boxes:
        box_rows(work, a.sim_frames, a.only, a.compare)
        return
    print(
        f"{'row':38s} {'vis':>4s} {'recall':>6s} {'med':>6s} {'p99':>6s} {'max':>7s} "
        f"{'hid':>8s} {'IoUp1':>6s} {'IoUmd':>6s} {'lost':>5s}  targets: recall>=0.99 med<=0.3 "
        "p99<=1.5 hidden 0 IoU p1>=0.9 lost 0; x: misses its target (lost: clean UV "
        "frames recorded as another light)"
    )
    results: dict[str, Any] = {}
    n_rows = n_ok = 0
    for dish, bg in PHOTO_GRID:
        for nname, nui in NUISANCES.items():
            name = f"photo {dish}/{bg}/{nname}"
            if a.only and not any(o in name for o in a.only):
                continue
            scene = Scene(dish=dish, background=bg, hidden_fraction=0.2, seed=5, **nui)
            p = write_session(work / f"{dish}_{bg}_{len(results)}.mcap", scene, a.frames)
            r = evaluate(p, _dump_dir(a.dump, name))
            p.unlink()
            results[name] = r
            n_rows += 1
            n_ok += not misses(r)
            print(row(name, r) + _missed(r, a.dump), flush=True)
    if not a.no_sim:
        for dish, bg, sim in SIM_GRID:
            name = f"sim {dish}/{bg}/{','.join(f'{k}={v}' for k, v in sim.items()) or 'clean'}"
            if a.only and not any(o in name for o in a.only):
                continue
            sess = sim_session(work, dish, bg, sim, a.sim_frames)
            r = evaluate(sess, _dump_dir(a.dump, name))
            lab = run(sess, sess.parent / "dataset")["accuracy"]["grasp_error_px"]
            r["label_median"], r["label_p99"] = lab.get("median"), lab.get("p99")
            results[name] = r
            n_rows += 1
            n_ok += not misses(r)
            print(row(name, r) + _missed(r, a.dump), flush=True)
    print(f"\n{n_ok} of {n_rows} rows meet every target")
    if a.json:
        a.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
