"""Odometry corrected by the camera, on the simulated rig with slipping wheels.

    .venv/bin/python benchmarks/bench_fusion.py [--seconds 300] [--slip 0.05] [--width 320]
        [--dish soup-bowl] [--planner coverage|boustrophedon] [--moved DX,DY,DEG]

One sweep of `--seconds` rig time with `[sim] wheel_slip`, steering by the fused
pose (the default), and the same sweep steering by odometry alone, both driven by
`--planner` (`[sweep] planner`: the closed-loop coverage planner by default, or the
open-loop lanes). For each: the
raw odometry pose's distance to the truth (its drift), the fused pose's distance
to the truth at the same rig time (max and 99th percentile), the fraction of white
frames tracked and of fixes the filter used, the camera fixes' own distance to the
truth (max, 99th percentile) and how many of their axes came from one side of the
dish's box or none (rig.track.sides: a rail or the image border near), and the
robot's smallest distance to
where its body touches a guard rail (0 = it was against a rail), all from the
recorded session (`/robot/state`, `/robot/fused`, `/track/dish`, `/sim/truth`).

`--moved DX,DY,DEG` puts the simulated robot DX, DY mm and DEG degrees away from
where the sweep's odometry assumes it starts (a robot left elsewhere by an earlier
sweep, or put down by hand): the fused line then also says after how many fixes
the filter anchored on the camera and its error from one second after that on.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.coverage import reachable
from rig.robots.kinematics import BODY_RADIUS_MM, Pose
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import sim_config


def one(
    tmp: Path,
    seconds: float,
    slip: float,
    width: int,
    dish: str,
    track: bool,
    planner: str,
    moved: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> str:
    sections = {"sim": {"wheel_slip": slip}, "sweep": {"planner": planner}}
    cfg = load_config(sim_config(tmp, width, width * 9 // 16, sections))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    w = rig.sim
    w.pose = Pose(w.pose.x_mm + moved[0], w.pose.y_mm + moved[1], math.radians(moved[2]))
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

    def err(topic: str, after: float = -math.inf) -> np.ndarray:
        rows = [(x.data["t"], x.data["x_mm"], x.data["y_mm"]) for x in r.records([topic])]
        rows = [row for row in rows if row[0] >= after]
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
    at = {x.data["seq"]: x.data["dish_xy_mm"] for x in r.records([ch.TRUTH])}
    fix_err = np.array(
        [math.dist(t["fix_mm"], at[t["seq"]]) for t in tracks if t["found"] and t["seq"] in at]
    )
    # axes the fix took from one side of the box, or none (a rail or the border near)
    sided = [t["sides"] for t in tracks if t.get("sides")]
    line = (
        f"{'fused' if track else 'odometry':9s} odometry drift max {odo.max():6.1f} mm, "
        f"final {odo[-1]:6.1f} mm"
    )
    if fused.size:
        line += (
            f" | fused error max {fused.max():5.2f} mm, p99 {np.percentile(fused, 99):5.2f} mm"
            + camera_line(tracks, fix_err)
        )
        if sided:
            one = np.mean(
                [not (s[0] and s[2]) for s in sided] + [not (s[1] and s[3]) for s in sided]
            )
            line += f", axes not from both sides {100 * one:4.1f}%"
        if any(moved):
            used = [t for t in tracks if t["used"]]
            if used:
                late = err(ch.FUSED, used[0]["t"] + 1.0)
                late_max = f"{late.max():5.2f}" if late.size else "  n/a"
                line += (
                    f" | anchored at fix {tracks.index(used[0]) + 1}, error max {late_max} mm"
                    " from 1 s after"
                )
            else:
                line += " | never anchored on the camera"
    line += f" | min clearance to a rail {margin:5.2f} mm | wall {wall:.0f} s"
    return line


def camera_line(tracks: list[dict[str, Any]], fix_err: np.ndarray) -> str:
    """The tracker's part of a line: how many frames it found the dish in, how many of
    its fixes the filter used, and their error; said plainly when there were none (a
    dish never found, a sweep too short for a white frame's result)."""
    if not tracks:
        return " | no /track/dish records: the tracker gave no result"
    line = (
        f" | tracked {100 * np.mean([t['found'] for t in tracks]):5.1f}%,"
        f" fixes used {100 * np.mean([t['used'] for t in tracks]):5.1f}%"
    )
    if not fix_err.size:
        return line + f" | no camera fixes: the dish was not found in {len(tracks)} results"
    return line + (
        f" | fix error max {fix_err.max():5.2f} mm, p99 {np.percentile(fix_err, 99):5.2f} mm"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--slip", type=float, default=0.05)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--dish", default="soup-bowl")
    ap.add_argument("--planner", default="coverage", choices=("coverage", "boustrophedon"))
    ap.add_argument("--moved", default="0,0,0", help="DX,DY,DEG from the assumed start")
    args = ap.parse_args()
    dx, dy, deg = (float(v) for v in args.moved.split(","))
    print(
        f"load average {os.getloadavg()[0]:.1f}; {args.dish}, {args.seconds:g} s rig time, "
        f"wheel_slip {args.slip}, {args.width} px wide, planner {args.planner}, "
        f"robot moved {dx:g}, {dy:g} mm, {deg:g} deg from where odometry starts"
    )
    for track in (True, False):
        with tempfile.TemporaryDirectory() as tmp:
            print(
                one(
                    Path(tmp),
                    args.seconds,
                    args.slip,
                    args.width,
                    args.dish,
                    track,
                    args.planner,
                    (dx, dy, deg),
                )
            )


if __name__ == "__main__":
    main()
