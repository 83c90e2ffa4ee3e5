"""Tight boxes through the whole `rig annotate` pipeline (pairing, the sweep's track of
each white frame, motion compensation, labels) on simulated sessions, against
/sim/truth: per session the pairs, box IoU p1 / median / min, how many below 0.9 and
0.8 (target: >= 99 % at 0.9, none below 0.8), and the label keypoints outside their own
box (target: none). Every label is scored, kept or dropped as a duplicate.

    .venv/bin/python benchmarks/bench_boxes.py --work /tmp/boxes          # the default set
    .venv/bin/python benchmarks/bench_boxes.py --work /tmp/boxes --sessions soup-bowl:rack:7
    .venv/bin/python benchmarks/bench_boxes.py --work /tmp/boxes --worst 5  # the worst pairs

Sessions are DISH:BACKGROUND:SEED, recorded by `rig sweep --sim` from examples/sim.toml
with that background and seed (reused when WORK already holds them). The README's job
is soup-bowl:green:1 at 900 frames. DISH:BACKGROUND:SEED:khepera puts the dish on the
tilting Khepera whatever its size: the sweep refuses a dish that does not hide the
Khepera (the sauce dish, the rice bowl ride the E-puck, untilted), but the simulator draws
no robot body, so this is how those dishes are seen tilted (--tilted adds both on the
Khepera on green, black and rack to the sessions).
"""

from __future__ import annotations

import argparse
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from rig.annotate.accuracy import Accuracy  # noqa: E402
from rig.annotate.boxes import iou  # noqa: E402
from rig.annotate.pipeline import Options, annotate  # noqa: E402

DEFAULT = (
    "soup-bowl:green:1,soup-bowl:green:2,soup-bowl:black:3,soup-bowl:rack:7,"
    "dinner-plate:rack:6,dinner-plate:green:10,dinner-plate:black:13,"
    "rice-bowl:black:5,rice-bowl:green:8,rice-bowl:rack:11,"
    "sauce-dish:rack:4,sauce-dish:green:9,sauce-dish:black:12"
)
TILTED = (
    "rice-bowl:green:14:khepera,rice-bowl:black:15:khepera,rice-bowl:rack:16:khepera,"
    "sauce-dish:green:17:khepera,sauce-dish:black:18:khepera,sauce-dish:rack:19:khepera"
)


def config(work: Path, background: str) -> Path:
    """examples/sim.toml with another background (the catalog found from WORK)."""
    text = (ROOT / "examples/sim.toml").read_text()
    text = re.sub(r'(?m)^background = "\w+"', f'background = "{background}"', text)
    text = re.sub(
        r'(?m)^catalog = "dishes.toml"', f'catalog = "{ROOT / "examples/dishes.toml"}"', text
    )
    path = work / f"sim_{background}.toml"
    path.write_text(text)
    return path


def session(
    work: Path, dish: str, background: str, seed: int, frames: int, robot: str = ""
) -> Path:
    path = work / f"v_{dish}_{background}_{seed}{'_' + robot if robot else ''}.mcap"
    if robot and not path.exists():
        forced_sweep(config(work, background), dish, robot, seed, frames, path)
    if not path.exists():
        cmd = [sys.executable, "-m", "rig.cli", "sweep", "--sim", "--config"]
        cmd += [str(config(work, background)), "--dish", dish, "--seed", str(seed)]
        cmd += ["--frames", str(frames), "--out", str(path), "--force"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return path


def forced_sweep(cfg_path: Path, dish: str, robot: str, seed: int, frames: int, out: Path) -> None:
    """What `rig sweep --sim --robot ROBOT --tilt` records, without its refusal of a dish
    too small to hide the robot (the simulator draws no body: the dish is seen as it
    would be on the tilt platform)."""
    import dataclasses

    from rig.config import load_config
    from rig.rig import open_sim_rig
    from rig.sweep import run_sweep

    cfg = load_config(cfg_path)
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, seed=seed))
    d, r = cfg.catalog.get(dish), cfg.robot(robot)
    rig = open_sim_rig(cfg, d, r, r.has_tilt)
    run_sweep(rig, cfg, d, r, out, frames=frames, sim=True)


def scored(path: Path) -> list[dict[str, Any]]:
    """Every pair's box, truth and keypoints as the pipeline scored them."""
    rows: list[dict[str, Any]] = []
    inner = Accuracy.pair

    def pair(self: Accuracy, truth_w: Any, grasp: Any, keypoints: Any, box: Any, *a: Any) -> None:
        if truth_w and truth_w.get("box_px") and box is not None:
            out = 0.0
            for x, y, v in keypoints or []:
                if v > 0:
                    out = max(out, box[0] - (x - 0.5), (x + 0.5) - box[2])
                    out = max(out, box[1] - (y - 0.5), (y + 0.5) - box[3])
            rows.append(
                {
                    "seq": truth_w.get("seq"),
                    "iou": iou(box, truth_w["box_px"]),
                    "box": [round(float(v), 1) for v in box],
                    "truth": [round(float(v), 1) for v in truth_w["box_px"]],
                    "kp_out": out,
                }
            )
        inner(self, truth_w, grasp, keypoints, box, *a)

    Accuracy.pair = pair  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory(prefix="bench_boxes_") as tmp:
            annotate([path], Options(out=Path(tmp) / "ds", workers=0, executor="inline"))
    finally:
        Accuracy.pair = inner  # type: ignore[method-assign]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--work", type=Path, required=True, help="folder for the sessions")
    ap.add_argument("--sessions", default=DEFAULT, help="DISH:BACKGROUND:SEED,...")
    ap.add_argument("--frames", type=int, default=600, help="frames per new session")
    ap.add_argument("--worst", type=int, default=0, help="also list this many worst pairs")
    ap.add_argument(
        "--tilted", action="store_true", help="also the small dishes tilted on the Khepera"
    )
    a = ap.parse_args()
    if a.tilted:
        a.sessions += "," + TILTED
    a.work.mkdir(parents=True, exist_ok=True)
    print(
        f"{'session':28s} {'pairs':>5s} {'IoUp1':>6s} {'IoUmd':>6s} {'min':>6s} {'<0.9':>5s} "
        f"{'<0.8':>5s} {'kp out':>6s}  target: >= 99 % at 0.9, none below 0.8, no kp out"
    )
    total = [0, 0, 0, 0]
    for spec in a.sessions.split(","):
        dish, bg, seed, *robot = spec.split(":")
        frames = 900 if spec == "soup-bowl:green:1" else a.frames
        rows = scored(session(a.work, dish, bg, int(seed), frames, *robot))
        v = np.array([r["iou"] for r in rows]) if rows else np.array([math.nan])
        below9, below8 = int((v < 0.9).sum()), int((v < 0.8).sum())
        kp = sum(1 for r in rows if r["kp_out"] > 1e-6)
        ok = rows and below9 <= 0.01 * v.size and below8 == 0 and kp == 0
        print(
            f"{spec:28s} {len(rows):>5d} {np.percentile(v, 1):>6.3f} {np.median(v):>6.3f} "
            f"{v.min():>6.3f} {below9:>5d} {below8:>5d} {kp:>6d}  {'ok' if ok else 'MISS'}",
            flush=True,
        )
        for r in sorted(rows, key=lambda r: r["iou"])[: a.worst]:
            print(f"    white {r['seq']}: IoU {r['iou']:.3f} box {r['box']} truth {r['truth']}")
        total = [total[0] + len(rows), total[1] + below9, total[2] + below8, total[3] + kp]
    print(
        f"all: {total[0]} pairs, {total[1]} below 0.9, {total[2]} below 0.8, "
        f"{total[3]} with a keypoint outside its box"
    )


if __name__ == "__main__":
    main()
