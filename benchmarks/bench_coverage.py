"""Rig time to 95 % dataset coverage, closed loop against open loop, per catalog dish.

    .venv/bin/python benchmarks/bench_coverage.py [--width 320] [--cap 300] [--dish NAME]
        [--open-cap SECONDS] [--agreement] [--speed epuck2=60]

For each dish of examples/dishes.toml, two simulated sweeps on the same arena and
bins (rig.coverage, docs/coverage.md): `[sweep] planner = "coverage"` (closed loop,
toward the emptiest bins) and `"boustrophedon"` (today's open-loop path), each
`--until-coverage 0.95` capped at `--cap` rig seconds. Prints the rig time each
took to reach 95 % (">cap" when it did not, with the coverage reached), the ratio,
and unique pairs per rig minute (the sweep's estimate of pairs `rig annotate`
keeps). `--agreement` also annotates each closed-loop session and prints the
dataset coverage and kept pairs `rig annotate` counts beside the sweep's estimate.

Runs at a small resolution (`--width`) so it takes minutes: the bins scale with the
image, and so does the dedup threshold (`[coverage] dedup_px` for the sweep's
estimate, `--dedup-px` for annotate): 8 px at 1280 wide, 2 px at 320, the same mm
on the arena, so unique pairs per minute are those of the full-size rig.
Targets: closed loop >= 2x faster to 95 %, >= 600 unique pairs per rig minute.
`--speed KIND=MM_S` drives robots of that kind at another `speed_mm_s` than
examples/sim.toml (the E-puck2 at its top speed, 128 mm/s): unique pairs per minute
scale with it where the dish moves less than dedup's threshold between pairs, as
at 60 mm/s with the camera above about 415 mm (docs/coverage.md, "Figures").
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import RigConfig, load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def sized(cfg: RigConfig, width: int, planner: str) -> RigConfig:
    cam = cfg.camera
    height = round(cam.height * width / cam.width)
    return dataclasses.replace(
        cfg,
        camera=dataclasses.replace(cam, width=width, height=height),
        sweep=dataclasses.replace(cfg.sweep, planner=planner),
        coverage=dataclasses.replace(cfg.coverage, dedup_px=dedup_px(cam.width, width)),
    )


def dedup_px(full: int, width: int) -> float:
    """Dedup's 8 px at full resolution, in this run's pixels: the same mm on the arena."""
    return 8.0 * width / full


def sweep(cfg: RigConfig, dish: str, out: Path, cap: float) -> dict[str, float | str]:
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=robot.has_tilt)
    w0 = time.perf_counter()
    try:
        res = run_sweep(rig, cfg, d, robot, out, seconds=cap, sim=True, until_coverage=0.95)
    finally:
        rig.close()
    p, f = res.progress, res.figures
    assert f is not None
    return {
        "t": p.t_elapsed,
        "reached": res.stopped_by == "coverage",
        "coverage": f.dataset,
        "bins": f"{f.bins_full}/{f.bins}",
        "unique_per_min": 60 * p.unique / max(1e-9, p.t_elapsed),
        "wall": time.perf_counter() - w0,
    }


def annotated(session: Path, out: Path, px: float) -> tuple[float, int]:
    from rig.annotate.dedup import DedupConfig
    from rig.annotate.pipeline import Options, annotate

    s = annotate([session], Options(out=out, workers=1, dedup=DedupConfig(px=px)))
    return float(s["coverage"]["dataset_coverage"]), int(s["pairs_kept"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--cap", type=float, default=300.0, help="rig seconds per sweep")
    ap.add_argument("--open-cap", type=float, help="rig seconds for the open loop (default: --cap)")
    ap.add_argument("--dish", action="append", help="only these dishes")
    ap.add_argument("--agreement", action="store_true")
    ap.add_argument("--speed", action="append", default=[], help="KIND=MM_S, e.g. epuck2=60")
    a = ap.parse_args()
    base = load_config(ROOT / "examples" / "sim.toml")
    for kv in a.speed:
        kind, _, v = kv.partition("=")
        base = dataclasses.replace(
            base,
            robots=tuple(
                dataclasses.replace(r, speed_mm_s=float(v)) if r.kind == kind else r
                for r in base.robots
            ),
        )
    dishes = a.dish or [d.name for d in base.catalog.dishes]
    speeds = ", ".join(f"{r.kind} {r.speed_mm_s:g} mm/s" for r in base.robots)
    print(
        f"load average {os.getloadavg()[0]:.1f}; {a.width} px wide, cap {a.cap:g} s rig time; "
        f"{speeds}"
    )
    print(
        f"{'dish':14s} {'bins':>5s} {'closed s':>9s} {'open s':>9s} {'speed-up':>9s} "
        f"{'closed u/min':>12s} {'open u/min':>10s}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for name in dishes:
            r = {}
            caps = {"coverage": a.cap, "boustrophedon": a.open_cap or a.cap}
            for planner, cap in caps.items():
                out = Path(tmp) / f"{name}-{planner}.mcap"
                r[planner] = sweep(sized(base, a.width, planner), name, out, cap)
            c, o = r["coverage"], r["boustrophedon"]

            def t(x: dict[str, float | str]) -> str:
                return (
                    f"{x['t']:.0f}"
                    if x["reached"]
                    else f">{float(x['t']):.0f} ({100 * float(x['coverage']):.0f}%)"
                )

            ratio = (
                f"{float(o['t']) / float(c['t']):.1f}x"
                if c["reached"] and o["reached"]
                else (f">{float(o['t']) / float(c['t']):.1f}x" if c["reached"] else "n/a")
            )
            print(
                f"{name:14s} {str(c['bins']).split('/')[1]:>5s} {t(c):>9s} {t(o):>9s} "
                f"{ratio:>9s} {float(c['unique_per_min']):12.0f} "
                f"{float(o['unique_per_min']):10.0f}",
                flush=True,
            )
            if a.agreement:
                px = dedup_px(base.camera.width, a.width)
                cov, kept = annotated(Path(tmp) / f"{name}-coverage.mcap", Path(tmp) / name, px)
                print(
                    f"  agreement: sweep estimate {100 * float(c['coverage']):.1f} % "
                    f"({c['bins']} bins), rig annotate {100 * cov:.1f} %, {kept} kept pairs",
                    flush=True,
                )


if __name__ == "__main__":
    main()
