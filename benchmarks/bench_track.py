"""The dish tracker on simulated sessions: accuracy against the truth and cost.

    .venv/bin/python benchmarks/bench_track.py [--frames N] [--width W]

For every catalog dish, on green, black and rack backgrounds, clean and with fog,
glare and motion blur, one sweep (tilting where the dish's robot has the platform;
short camera-height and tilt periods so a few seconds visit many heights and
tilts) is recorded with the tracker running as it does in `rig sweep`. Then:

- accuracy: for each white frame whose dish is fully in view (the truth's box
  does not touch the image border), the distance from the tracked centre
  (`/track/dish` centre_px) to the centre of the truth's `box_px`, in
  full-resolution pixels; a frame with no fix counts as a miss. Prints the
  fraction within 2 px, the median and the 99th percentile;
- cost: the tracker re-run on the session's decoded white frames, in the same
  order, CPU ms per frame of the calling thread (`time.thread_time`, what one core
  spends, not inflated by other processes on a loaded machine) and wall ms.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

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
from rig.track.dish import DishTracker
from tests.simrig import sim_config

NOISY = {"fog": 0.5, "glare_spots": 3, "motion_blur": True}


def session(tmp: Path, dish: str, bg: str, noisy: bool, frames: int, width: int) -> Path:
    sim: dict[str, object] = {"background": bg, "seed": 5}
    if noisy:
        sim.update(NOISY)
    sections = {"sim": sim, "sweep": {"z_period_s": 8, "tilt_period_s": 5}}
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


def measure(path: Path) -> dict[str, float]:
    r = SessionReader(path)
    meta = r.metadata()
    w, h = int(meta[ch.META_CAMERA]["width"]), int(meta[ch.META_CAMERA]["height"])
    truth = {x.data["seq"]: x.data for x in r.records([ch.TRUTH])}
    tracks = {x.data["seq"]: x.data for x in r.records([ch.TRACK])}
    errs: list[float] = []
    tilts: list[float] = []
    for seq, tr in truth.items():
        box = tr["box_px"]
        if tr["light"] != "white" or box is None:
            continue
        if not (box[0] > 0.5 and box[1] > 0.5 and box[2] < w - 1.5 and box[3] < h - 1.5):
            continue
        fix = tracks.get(seq)
        if fix is None:  # the last white frame's result is taken after the sweep ends
            continue
        c = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
        e = math.dist(fix["centre_px"], c) if fix["found"] else math.inf
        errs.append(e)
        tilts.append(tr["tilt_deg"])
    cpu, wall = replay(r, meta)
    a = np.array(errs)
    return {
        "n": float(a.size),
        "within2": float(np.mean(a <= 2.0)) if a.size else math.nan,
        "p50": float(np.median(a)) if a.size else math.nan,
        "p99": float(np.percentile(a, 99)) if a.size else math.nan,
        "max_tilt": max(tilts, default=0.0),
        "cpu_ms": cpu,
        "wall_ms": wall,
    }


def replay(r: SessionReader, meta: dict[str, dict[str, str]]) -> tuple[float, float]:
    """The tracker's cost per white frame on this session's frames."""
    cam = meta[ch.META_CAMERA]
    dish_meta = meta[ch.META_DISH]
    fx = float(cam["fx"])
    h0 = float(cam["height_at_zero_mm"])
    cfg = load_config_from_meta(meta)
    d = cfg.catalog.get(dish_meta["name"])
    kind = meta[ch.META_SESSION]["robot_kind"]
    tilt = meta[ch.META_SESSION]["tilt"] == "true"
    rim_z = dish_base_z_mm(d, kind, tilt)
    light = {x.data["seq"]: x.data["light"] for x in r.records([ch.FRAME])}
    z = [x.data["z_mm"] for x in r.records([ch.GUIDE])]
    tracker = DishTracker()
    cpu = wall = 0.0
    n = 0
    for i, rec in enumerate(r.records([ch.IMAGE])):
        seq = rec.data["seq"]
        if light.get(seq) != "white":
            continue
        img = cv2.imdecode(np.frombuffer(decode_image_message(rec.data), np.uint8), 1)
        r_exp = d.diameter_mm / 2 * fx / (h0 + z[min(i, len(z) - 1)] - rim_z)
        c0, w0 = time.thread_time(), time.perf_counter()
        tracker.follow(img, r_exp)
        cpu += time.thread_time() - c0
        wall += time.perf_counter() - w0
        n += 1
    return 1e3 * cpu / max(1, n), 1e3 * wall / max(1, n)


def load_config_from_meta(meta: dict[str, dict[str, str]]):  # type: ignore[no-untyped-def]
    tmp = Path(tempfile.mkdtemp())
    (tmp / "rig.toml").write_text(meta[ch.META_CONFIG]["toml"])
    from tests.simrig import ROOT

    (tmp / "dishes.toml").write_text((ROOT / "examples" / "dishes.toml").read_text())
    return load_config(tmp / "rig.toml")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--width", type=int, default=1280)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}; {args.width} px wide, {args.frames} frames each")
    print(
        f"{'dish':13s} {'background':10s} {'noise':6s} {'frames':>6s} {'<=2px':>7s} "
        f"{'p50 px':>7s} {'p99 px':>7s} {'tilt°':>6s} {'cpu ms':>7s} {'wall ms':>7s}"
    )
    total = hit = 0.0
    cpu: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        cat = load_config(sim_config(Path(tmp) / "cat")).catalog
        for dish in [x.name for x in cat.dishes]:
            for bg in ("green", "black", "rack"):
                for noisy in (False, True):
                    path = session(Path(tmp), dish, bg, noisy, args.frames, args.width)
                    m = measure(path)
                    total += m["n"]
                    hit += m["within2"] * m["n"]
                    cpu.append(m["cpu_ms"])
                    print(
                        f"{dish:13s} {bg:10s} {'yes' if noisy else 'no':6s} {int(m['n']):6d} "
                        f"{100 * m['within2']:6.1f}% {m['p50']:7.2f} {m['p99']:7.2f} "
                        f"{m['max_tilt']:6.1f} {m['cpu_ms']:7.2f} {m['wall_ms']:7.2f}"
                    )
                    path.unlink()
    print(
        f"all: {100 * hit / max(1, total):.2f}% of {int(total)} white frames with the dish "
        f"fully in view within 2 px; tracker CPU {np.mean(cpu):.2f} ms/frame mean, "
        f"{max(cpu):.2f} worst session"
    )


if __name__ == "__main__":
    main()
