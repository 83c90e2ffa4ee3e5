"""The dish tracker on simulated and photo-based sessions: accuracy against the truth
and cost per frame on one core.

    .venv/bin/python benchmarks/bench_track.py [--frames N] [--width W] [--dish NAME ...]
        [--background BG ...] [--no-noise] [--no-photo] [--no-sim] [--dump DIR]
        [--baseline FILE] [--repeat N]

Simulated sessions: for every catalog dish, on green, black and rack backgrounds,
clean and with fog, glare and motion blur, one sweep (tilting where the dish's robot
has the platform; short camera-height and tilt periods so a few seconds visit many
heights and tilts) is recorded with the tracker running as it does in `rig sweep`.

Photo sessions (tests/photorig: scikit-image photographs, a renderer that shares no
code with rig.sim): every photo dish on every photo background, tilted 12°, written
through the documented session format; the tracker is run on them offline, as it runs
in a sweep but with no pose prediction (the photo rig has no robot), so only its own
constant-velocity prediction and whole-frame acquisition.

- accuracy: for each white frame whose dish is fully in view (the truth's box does not
  touch the image border), the distance from the tracked centre (`/track/dish`
  centre_px; for photo sessions, the offline run's) to the centre of the truth's
  `box_px`, in full-resolution pixels; a frame with no fix counts as a miss. Prints
  the fraction within 2 px, the median and the 99th percentile of the error;
- cost: the tracker re-run on the session's decoded white frames, in order, on this
  thread with OpenCV's own threads off (`cv2.setNumThreads(1)`): CPU ms per frame of
  the calling thread (`time.thread_time`: what one core spends, not inflated by other
  processes on a loaded machine), median, 99th percentile and largest over the
  frames, and how many frames took more than the 3 ms budget (of how many).
- `--dump DIR`: each miss (> 2 px) as a PNG crop around the dish, truth box in green,
  the tracker's box in red (none when not found), named dish_bg_seq_error.png.
- `--baseline FILE`: another version's rig/track/dish.py (e.g. from `git show
  REV:rig/track/dish.py`), replayed on the same decoded frames in the same run, frame by
  frame alternating with this version (who goes first alternates too), with no pose
  prediction for either: a second line per row, `base`, and a `this` line for this
  version's offline replay, so before/after ratios share the machine's load.
- `--repeat N`: the replays done N times (new trackers each time; they do the same
  work on the same frames), each frame's CPU time the least of the N: on a loaded
  machine one frame's time can be inflated many-fold by other processes (caches,
  preemption), which the max and the frames over budget would report as the
  tracker's. The sweep's recorded fixes are unchanged; only the times are.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot, dish_base_z_mm
from rig.session import SessionReader
from rig.session import channels as ch
from rig.session.reader import decode_image_message
from rig.sweep import run_sweep
from rig.track.dish import DishFix, DishTracker
from tests.simrig import sim_config

NOISY = {"fog": 0.5, "glare_spots": 3, "motion_blur": True}
SIM_BACKGROUNDS = ("green", "black", "rack")
BUDGET_MS = 3.0  # issue 13: the tracker's CPU time per white frame on one core


@dataclass
class Row:
    errs: list[float]
    ms: list[float]
    max_tilt: float


@dataclass(frozen=True)
class WhiteFrame:
    seq: int
    image: np.ndarray
    expected_radius_px: float
    camera_height_mm: float
    principal_px: tuple[float, float]
    truth: dict[str, object]


def sim_session(tmp: Path, dish: str, bg: str, noisy: bool, frames: int, width: int) -> Path:
    sim: dict[str, object] = {"background": bg, "seed": 5}
    if noisy:
        sim.update(NOISY)
    sections: dict[str, dict[str, object]] = {
        "sim": sim,
        "sweep": {"z_period_s": 8, "tilt_period_s": 5},
    }
    name = f"{dish}_{bg}_{'noisy' if noisy else 'clean'}"
    cfg = load_config(sim_config(tmp / name, width, width * 9 // 16, sections))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp / f"{name}.mcap"
    try:
        run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
    finally:
        rig.close()
    return out


def photo_session(tmp: Path, dish: str, bg: str, frames: int, width: int) -> Path:
    from tests.photorig import Scene, write_session

    scene = Scene(
        width=width,
        height=width * 9 // 16,
        dish=dish,
        background=bg,
        tilt_deg=12.0,
        speed_px_per_frame=3.0,
        noise_sigma=2.0,
        glare_spots=2,
        seed=7,
    )
    return write_session(tmp / f"photo_{dish}_{bg}.mcap", scene, frames)


def rim_z_mm(meta: dict[str, dict[str, str]]) -> float:
    """The rim's height over the floor, as the sweep's tracking step computes it."""
    s = meta[ch.META_SESSION]
    name = meta[ch.META_DISH]["name"]
    if name.startswith("photo-"):
        return 0.0  # the photo rig's dish is a flat disc on the floor
    cfg = load_config(sim_config(Path(tempfile.mkdtemp())))
    return dish_base_z_mm(cfg.catalog.get(name), s["robot_kind"], s["tilt"] == "true")


def white_frames(r: SessionReader) -> Iterator[WhiteFrame]:
    """Each white frame with the expected rim radius from the catalog diameter and the
    camera height of the guide state recorded last before it."""
    meta = r.metadata()
    fx = float(meta[ch.META_CAMERA]["fx"])
    pp = float(meta[ch.META_CAMERA]["cx"]), float(meta[ch.META_CAMERA]["cy"])
    diameter = float(meta[ch.META_DISH]["diameter_mm"])
    rim = rim_z_mm(meta)
    truth = {x.data["seq"]: x.data for x in r.records([ch.TRUTH])}
    light = {x.data["seq"]: x.data["light"] for x in r.records([ch.FRAME])}
    cam_h = math.nan
    for rec in r.records([ch.GUIDE, ch.IMAGE]):
        if rec.topic == ch.GUIDE:
            cam_h = float(rec.data["camera_height_mm"])
            continue
        seq = rec.data["seq"]
        if light.get(seq) != "white" or not math.isfinite(cam_h):
            continue
        img = cv2.imdecode(np.frombuffer(decode_image_message(rec.data), np.uint8), 1)
        if img is None:
            raise SystemExit(f"{r.path}: frame {seq} is not a decodable image")
        r_exp = diameter / 2 * fx / (cam_h - rim)
        yield WhiteFrame(seq, img, r_exp, cam_h, pp, truth.get(seq, {}))


def replay(r: SessionReader, repeat: int = 1) -> tuple[dict[int, DishFix], list[float]]:
    """The tracker run on the session's white frames in order: fixes and CPU ms each."""
    ((fixes, ms),) = replay_all(r, [DishTracker], repeat)
    return fixes, ms


def replay_all(
    r: SessionReader, makers: list[Any], repeat: int = 1
) -> list[tuple[dict[int, DishFix], list[float]]]:
    """Several trackers (made by `makers`) on the same frames, interleaved (the first
    to run alternates); `repeat` times with new trackers, keeping per frame the least
    CPU time (a tracker does the same work on the same frames: the least is the cost
    with the least interference from the machine's other processes)."""
    frames: Any = list(white_frames(r)) if repeat > 1 else white_frames(r)  # kept: 2.8 MB each
    out: list[tuple[dict[int, DishFix], list[float]]] = [({}, []) for _ in makers]
    for rep in range(max(1, repeat)):
        trackers = [m() for m in makers]
        for i, f in enumerate(frames):
            order = list(range(len(trackers)))
            for k in order[i % len(order) :] + order[: i % len(order)]:
                c0 = time.thread_time()
                fix = trackers[k].follow(
                    f.image, f.expected_radius_px, None, f.camera_height_mm, f.principal_px
                )
                ms = 1e3 * (time.thread_time() - c0)
                fixes, times = out[k]
                if rep:
                    times[i] = min(times[i], ms)
                    continue
                times.append(ms)
                fixes[f.seq] = DishFix(
                    fix.found, fix.centre_px, fix.radius_px, fix.box_px, fix.confidence, fix.edges
                )
    return out


def load_baseline(path: Path) -> Any:
    """The DishTracker class of another version's dish.py (it imports this rig's other
    modules, e.g. rig.track.floor)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("baseline_dish", path)
    if spec is None or spec.loader is None or not path.is_file():
        raise SystemExit(f"--baseline {path}: not a Python file")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod.DishTracker


def in_view(box: list[float] | None, w: int, h: int) -> bool:
    if box is None:
        return False
    return box[0] > 0.5 and box[1] > 0.5 and box[2] < w - 1.5 and box[3] < h - 1.5


def measure(
    path: Path,
    recorded: bool,
    dump: Path | None,
    tag: str,
    replayed: tuple[dict[int, DishFix], list[float]] | None = None,
    repeat: int = 1,
) -> Row:
    r = SessionReader(path)
    meta = r.metadata()
    w, h = int(meta[ch.META_CAMERA]["width"]), int(meta[ch.META_CAMERA]["height"])
    fixes, ms = replay(r, repeat) if replayed is None else replayed
    if recorded:  # what the sweep itself recorded, with its pose prediction
        fixes = {}
        for x in r.records([ch.TRACK]):
            d = x.data
            if d["found"]:
                fixes[d["seq"]] = DishFix(
                    True, tuple(d["centre_px"]), d["radius_px"], tuple(d["box_px"]),
                    d["confidence"], d["edges"],
                )  # fmt: skip
            else:
                fixes[d["seq"]] = DishFix.none()
    errs: list[float] = []
    tilts: list[float] = []
    misses: list[tuple[int, float]] = []
    for x in r.records([ch.TRUTH]):
        tr = x.data
        box = tr["box_px"]
        if tr["light"] != "white" or not in_view(box, w, h):
            continue
        fix = fixes.get(tr["seq"])
        if fix is None:  # the last white frame's result is taken after the sweep ends
            continue
        c = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        e = math.dist(fix.centre_px, c) if fix.found else math.inf
        errs.append(e)
        tilts.append(tr["tilt_deg"])
        if e > 2.0:
            misses.append((tr["seq"], e))
    if dump is not None and misses:
        dump_misses(r, dict(misses), fixes, dump, tag)
    return Row(errs, ms, max(tilts, default=0.0))


def dump_misses(
    r: SessionReader, misses: dict[int, float], fixes: dict[int, DishFix], out: Path, tag: str
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for f in white_frames(r):
        if f.seq not in misses:
            continue
        box = f.truth["box_px"]
        assert isinstance(box, list)
        img = f.image.copy()
        cv2.rectangle(img, _pt(box[0], box[1]), _pt(box[2], box[3]), (0, 255, 0), 1)
        fix = fixes[f.seq]
        if fix.found:
            b = fix.box_px
            cv2.rectangle(img, _pt(b[0], b[1]), _pt(b[2], b[3]), (0, 0, 255), 1)
            cv2.circle(img, _pt(*fix.centre_px), 2, (0, 0, 255), -1)
        m = int(0.4 * (box[2] - box[0])) + 10
        crop = img[
            max(0, int(box[1]) - m) : int(box[3]) + m, max(0, int(box[0]) - m) : int(box[2]) + m
        ]
        crop = cv2.resize(crop, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
        e = misses[f.seq]
        cv2.imwrite(str(out / f"{tag}_{f.seq:05d}_{min(e, 999):.1f}.png"), crop)


def _pt(x: float, y: float) -> tuple[int, int]:
    return int(round(x)), int(round(y))


def line(name: str, bg: str, noise: str, row: Row) -> str:
    a = np.array(row.errs)
    ms = np.array(row.ms)
    n = a.size
    within = 100 * float(np.mean(a <= 2.0)) if n else math.nan
    p50 = float(np.median(a)) if n else math.nan
    p99 = float(np.percentile(a, 99)) if n else math.nan
    m50 = float(np.median(ms)) if ms.size else math.nan
    m99 = float(np.percentile(ms, 99)) if ms.size else math.nan
    mmax = float(ms.max()) if ms.size else math.nan
    over = int(np.count_nonzero(ms > BUDGET_MS))
    return (
        f"{name:16s} {bg:8s} {noise:6s} {n:6d} {within:6.1f}% {p50:7.2f} {p99:7.2f} "
        f"{row.max_tilt:6.1f} {m50:7.2f} {m99:7.2f} {mmax:7.2f} {over:4d}/{ms.size:<4d}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--dish", action="append", help="only these dishes (sim or photo names)")
    ap.add_argument("--background", action="append", help="only these backgrounds")
    ap.add_argument("--no-noise", action="store_true", help="sim: clean sessions only")
    ap.add_argument("--no-sim", action="store_true")
    ap.add_argument("--no-photo", action="store_true")
    ap.add_argument("--dump", type=Path, help="write each miss as a PNG here")
    ap.add_argument("--baseline", type=Path, help="another version's rig/track/dish.py")
    ap.add_argument(
        "--repeat", type=int, default=1, help="replay N times, the least CPU time per frame"
    )
    args = ap.parse_args()
    base = load_baseline(args.baseline) if args.baseline else None

    def rows(path: Path, recorded: bool, tag: str) -> list[tuple[str, Row]]:
        if base is None:
            return [("", measure(path, recorded, args.dump, tag, repeat=args.repeat))]
        this, before = replay_all(SessionReader(path), [DishTracker, base], args.repeat)
        return [
            ("", measure(path, recorded, args.dump, tag, this)),
            ("this", measure(path, False, None, tag, this)),
            ("base", measure(path, False, None, tag, before)),
        ]

    cv2.setNumThreads(1)
    print(
        f"load average {os.getloadavg()[0]:.1f}; {args.width} px wide, {args.frames} frames "
        "each; tracker on one thread (cv2.setNumThreads(1))"
    )
    print(
        f"{'dish':16s} {'bg':8s} {'noise':6s} {'frames':>6s} {'<=2px':>7s} "
        f"{'p50 px':>7s} {'p99 px':>7s} {'tilt°':>6s} {'ms p50':>7s} {'ms p99':>7s} "
        f"{'ms max':>7s} {'>3 ms':>9s}"
    )
    keep_dish = set(args.dish or [])
    keep_bg = set(args.background or [])
    groups: dict[str, Row] = {}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        if not args.no_sim:
            cat = load_config(sim_config(tmp / "cat")).catalog
            for dish in [x.name for x in cat.dishes]:
                for bg in SIM_BACKGROUNDS:
                    if (keep_dish and dish not in keep_dish) or (keep_bg and bg not in keep_bg):
                        continue
                    for noisy in (False,) if args.no_noise else (False, True):
                        path = sim_session(tmp, dish, bg, noisy, args.frames, args.width)
                        noise = "noisy" if noisy else "clean"
                        for kind, row in rows(path, True, f"{dish}_{bg}_{noise}"):
                            print(line(dish, bg, kind or noise, row), flush=True)
                            _add(groups, f"sim {kind}".strip(), row)
                        path.unlink()
        if not args.no_photo:
            from tests.photorig import BACKGROUNDS, DISHES

            for dish in DISHES:
                for bg in BACKGROUNDS:
                    if (keep_dish and dish not in keep_dish) or (keep_bg and bg not in keep_bg):
                        continue
                    path = photo_session(tmp, dish, bg, args.frames, args.width)
                    for kind, row in rows(path, False, f"photo-{dish}_{bg}")[::2]:
                        print(line(f"photo-{dish}", bg, kind or "photo", row), flush=True)
                        _add(groups, f"photo {kind}".strip(), row)
                    path.unlink()
    for kind, row in groups.items():
        print(line(f"all {kind}", "", "", row))


def _add(groups: dict[str, Row], kind: str, row: Row) -> None:
    g = groups.setdefault(kind, Row([], [], 0.0))
    g.errs += row.errs
    g.ms += row.ms
    g.max_tilt = max(g.max_tilt, row.max_tilt)


if __name__ == "__main__":
    main()
