"""Odometry corrected by the camera, on the simulated rig with slipping wheels.

    .venv/bin/python benchmarks/bench_fusion.py [--seconds 300] [--slip 0.05] [--width 320]
        [--dish soup-bowl] [--planner coverage|boustrophedon]

One sweep of `--seconds` rig time with `[sim] wheel_slip`, steering by the fused
pose (the default), and the same sweep steering by odometry alone, both driven by
`--planner` (`[sweep] planner`: the closed-loop coverage planner by default, or the
open-loop lanes). For each: the
raw odometry pose's distance to the truth (its drift), the fused pose's distance
to the truth at the same rig time (max and 99th percentile), the fraction of white
frames tracked and of fixes the filter used, and the robot's smallest distance to
where its body touches a guard rail (0 = it was against a rail), all from the
recorded session (`/robot/state`, `/robot/fused`, `/track/dish`, `/sim/truth`).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.coverage import reachable
from rig.robots.kinematics import BODY_RADIUS_MM
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import sim_config


def one(
    tmp: Path, seconds: float, slip: float, width: int, dish: str, track: bool, planner: str
) -> str:
    sections = {"sim": {"wheel_slip": slip}, "sweep": {"planner": planner}}
    cfg = load_config(sim_config(tmp, width, width * 9 // 16, sections))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp / "s.mcap"
    t0 = time.perf_counter()
    try:
        run_sweep(rig, cfg, d, robot, out, seconds=seconds, sim=True, track=track)
    finally:
        rig.close()
    wall = time.perf_counter() - t0
    r = SessionReader(out)
    frames = {
        x.data["seq"]: x.data["t"] + (x.data["exposure_s"] + x.data["readout_s"]) / 2
        for x in r.records([ch.FRAME])
    }
    truth = np.array(
        [(frames[x.data["seq"]], *x.data["dish_xy_mm"]) for x in r.records([ch.TRUTH])]
    )
    tt, tx, ty = truth.T

    def err(topic: str) -> np.ndarray:
        rows = [(x.data["t"], x.data["x_mm"], x.data["y_mm"]) for x in r.records([topic])]
        if not rows:
            return np.zeros(0)
        a = np.array(rows)
        return np.asarray(
            np.hypot(a[:, 1] - np.interp(a[:, 0], tt, tx), a[:, 2] - np.interp(a[:, 0], tt, ty))
        )

    odo, fused = err(ch.ROBOT), err(ch.FUSED)
    a = reachable(
        cfg.arena.width_mm, cfg.arena.depth_mm, cfg.arena.guard_mm, BODY_RADIUS_MM[robot.kind]
    )
    margin = float(np.min([tx - a.x0, a.x1 - tx, ty - a.y0, a.y1 - ty]))
    tracks = [x.data for x in r.records([ch.TRACK])]
    line = (
        f"{'fused' if track else 'odometry':9s} odometry drift max {odo.max():6.1f} mm, "
        f"final {odo[-1]:6.1f} mm"
    )
    if fused.size:
        line += (
            f" | fused error max {fused.max():5.2f} mm, p99 {np.percentile(fused, 99):5.2f} mm"
            f" | tracked {100 * np.mean([t['found'] for t in tracks]):5.1f}%,"
            f" fixes used {100 * np.mean([t['used'] for t in tracks]):5.1f}%"
        )
    line += f" | min clearance to a rail {margin:5.2f} mm | wall {wall:.0f} s"
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--slip", type=float, default=0.05)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--dish", default="soup-bowl")
    ap.add_argument("--planner", default="coverage", choices=("coverage", "boustrophedon"))
    args = ap.parse_args()
    print(
        f"load average {os.getloadavg()[0]:.1f}; {args.dish}, {args.seconds:g} s rig time, "
        f"wheel_slip {args.slip}, {args.width} px wide, planner {args.planner}"
    )
    for track in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            print(
                one(Path(tmp), args.seconds, args.slip, args.width, args.dish, track, args.planner)
            )


if __name__ == "__main__":
    main()
