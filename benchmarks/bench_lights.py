"""Light switching on the simulated rig, scored against its truth, before and after
calibration.

    .venv/bin/python benchmarks/bench_lights.py [--frames N] [--full]

For each LED latency (0 … 3 frame periods), latency jitter (σ 0 … 3 ms), frame
rate (30 fps with the example's 5 ms exposure and 18.4 ms readout; 60 fps with
examples/sim60.toml's 2 + 6.5 ms) and every_n_frames (1, 2), the simulated LEDs
get that true latency and jitter ([sim] led_latency_ms, led_jitter_ms) and two
sweeps run:

  before  the config says what examples/sim.toml says (latency 3 ms, jitter 1 ms):
          the closed loop alone has to find the latency;
  after   `rig lights calibrate`'s measurement on that rig is written into the
          config first (latency, jitter, readout).

Printed per cell: frames pure (the sim's truth: one light in every row), frames
labelled correctly (label == truth), pairs per minute of rig time, and whether
the targets hold (>= 98 % pure and correct at 30 fps, N = 1, jitter <= 2 ms;
>= 95 % at 60 fps, jitter <= 2 ms). The first 10 frames (locking the phase) are
left out of the percentages.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import RigConfig, load_config
from rig.lighting.calibrate import fit, measure
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import sim_config

CAMERAS = {
    30: {"fps": 30, "exposure_ms": 5, "readout_ms": 18.4},
    60: {"fps": 60, "exposure_ms": 2, "readout_ms": 6.5},
}


def _config(
    tmp: Path, fps: int, n: int, true_ms: float, jitter_ms: float, told: dict[str, float]
) -> RigConfig:
    lights = {"every_n_frames": n, "latency_ms": told["latency_ms"], "jitter_ms": told["jitter_ms"]}
    camera = dict(CAMERAS[fps])
    camera["readout_ms"] = told.get("readout_ms", camera["readout_ms"])
    path = sim_config(tmp, 320, 180, {"lights": lights, "camera": camera})
    truth = (
        f"led_latency_ms = {true_ms}\nled_jitter_ms = {jitter_ms}\n"
        f"readout_ms = {CAMERAS[fps]['readout_ms']}\n"
    )
    path.write_text(path.read_text().replace("[sim]\n", "[sim]\n" + truth))
    return load_config(path)


def calibrated(tmp: Path, fps: int, n: int, true_ms: float, jitter_ms: float) -> dict[str, float]:
    cfg = _config(tmp, fps, n, true_ms, jitter_ms, {"latency_ms": 3.0, "jitter_ms": 1.0})
    d = cfg.catalog.dishes[0]
    rig = open_sim_rig(cfg, d, choose_robot(d, cfg.robots), use_tilt=False)
    period_ms = 1000.0 / fps
    spacing = max(
        6, math.ceil((2 * cfg.lights.latency_ms + 2 * period_ms) / period_ms)
    )  # as the CLI
    try:
        samples, sent = measure(rig.camera, rig.lights, rig.clock, spacing=spacing)
    finally:
        rig.close()
    cal = fit(samples, cfg.camera.height, cfg.camera.exposure_ms / 1e3, sent)
    return {
        "latency_ms": round(float(cal.latency_s) * 1e3, 4),
        "jitter_ms": round(float(cal.jitter_s) * 1e3, 4),
        "readout_ms": round(float(cal.readout_s) * 1e3, 4),
    }


def sweep(tmp: Path, cfg: RigConfig, frames: int) -> dict[str, float]:
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp / "s.mcap"
    try:
        res = run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
    finally:
        rig.close()
    r = SessionReader(out)
    label = {m.data["seq"]: m.data["light"] for m in r.records([ch.FRAME])}
    truth = {m.data["seq"]: m.data["light"] for m in r.records([ch.TRUTH])}
    seqs = sorted(truth)[10:]
    return {
        "pure": sum(truth[s] != "mixed" for s in seqs) / len(seqs),
        "correct": sum(label[s] == truth[s] for s in seqs) / len(seqs),
        "pairs_min": res.progress.pairs / (frames / cfg.camera.fps) * 60,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument(
        "--full",
        action="store_true",
        help="latency 0, 0.5 ... 3 periods x jitter 0, 1, 2, 3 ms (112 cells); default: "
        "latency 0, 1.5, 3 periods x jitter 0, 2 ms",
    )
    ap.add_argument("--quick", action="store_true", help="the default grid")
    args = ap.parse_args()
    lat_periods = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0] if args.full else [0.0, 1.5, 3.0]
    jitters = [0.0, 1.0, 2.0, 3.0] if args.full else [0.0, 2.0]
    print(f"light switching, {args.frames} frames a sweep, 320x180 (bench_lights.py)")
    print(
        f"{'fps':>3} {'N':>2} {'latency':>14} {'jit':>4} | {'before: pure':>12} {'correct':>7} "
        f"{'pairs/min':>9} | {'after: pure':>11} {'correct':>7} {'pairs/min':>9} | "
        f"{'calibrated as':>22} | target"
    )
    t0 = time.perf_counter()
    misses = 0
    for fps in (30, 60):
        for n in (1, 2):
            for lp in lat_periods:
                for jit in jitters:
                    true_ms = lp * 1000.0 / fps
                    with tempfile.TemporaryDirectory() as td:
                        tmp = Path(td)
                        before = sweep(
                            tmp,
                            _config(
                                tmp, fps, n, true_ms, jit, {"latency_ms": 3.0, "jitter_ms": 1.0}
                            ),
                            args.frames,
                        )
                        told = calibrated(tmp, fps, n, true_ms, jit)
                        after = sweep(tmp, _config(tmp, fps, n, true_ms, jit, told), args.frames)
                    goal = 0.98 if fps == 30 else 0.95
                    if jit <= 2.0 and (fps == 60 or n == 1):
                        ok = after["pure"] >= goal and after["correct"] >= goal
                        misses += not ok
                        verdict = f"{'met' if ok else 'MISSED'} (>= {100 * goal:g} %)"
                    else:
                        verdict = "-"
                    print(
                        f"{fps:>3} {n:>2} {true_ms:6.1f} ms {lp:3.1f}P {jit:4.1f} | "
                        f"{100 * before['pure']:11.1f}% {100 * before['correct']:6.1f}% "
                        f"{before['pairs_min']:9.0f} | {100 * after['pure']:10.1f}% "
                        f"{100 * after['correct']:6.1f}% {after['pairs_min']:9.0f} | "
                        f"{told['latency_ms']:6.2f} ±{told['jitter_ms']:4.2f} "
                        f"ro {told['readout_ms']:5.2f} | {verdict}",
                        flush=True,
                    )
    print(f"targets missed: {misses}; {time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    main()
