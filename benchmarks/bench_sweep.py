"""Wall-clock speed of a simulated sweep, at 1280x720 and at the test sizes.

    .venv/bin/python benchmarks/bench_sweep.py [--frames N]

Prints frames/s (wall), the ratio to the 30 fps camera it simulates, the time
split between rendering and the rest, and how many frames came out mixed.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from tests.simrig import small_config


def one(
    tmp: Path, width: int, height: int, frames: int, dish: str, **sim: object
) -> dict[str, float]:
    cfg = load_config(small_config(tmp, width=width, height=height, **sim))
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    render = rig.camera.read
    spent = [0.0]

    def timed_read():  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        try:
            return render()
        finally:
            spent[0] += time.perf_counter() - t

    rig.camera.read = timed_read  # type: ignore[method-assign]
    out = tmp / f"bench_{width}.mcap"
    t0 = time.perf_counter()
    res = run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
    wall = time.perf_counter() - t0
    rig.close()
    truth_mixed = sum(
        1 for r in SessionReader(out).records([ch.TRUTH]) if r.data["light"] == "mixed"
    )
    return {
        "fps": frames / wall,
        "render_ms": 1e3 * spent[0] / frames,
        "other_ms": 1e3 * (wall - spent[0]) / frames,
        "mixed_labelled": res.progress.by_light["mixed"],
        "mixed_true": truth_mixed,
        "pairs": res.progress.pairs,
        "mb": out.stat().st_size / 1e6,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--dish", default="soup-bowl")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        print(
            f"simulated sweep, {a.frames} frames of {a.dish} (nine markers, tilting), 30 fps camera"
        )
        print(
            f"{'size':>10} {'frames/s':>9} {'x real':>7} {'render ms':>10} {'rest ms':>8} "
            f"{'pairs':>6} {'mixed(ts)':>9} {'mixed(true)':>11} {'MB':>6}"
        )
        for w, h in ((1280, 720), (640, 360), (320, 180)):
            r = one(tmp, w, h, a.frames, a.dish)
            print(
                f"{w}x{h:<5} {r['fps']:9.1f} {r['fps'] / 30:7.2f} {r['render_ms']:10.2f} "
                f"{r['other_ms']:8.2f} {r['pairs']:6d} {r['mixed_labelled']:9d} "
                f"{r['mixed_true']:11d} {r['mb']:6.1f}"
            )
        r = one(tmp, 1280, 720, a.frames // 2, a.dish, fog=0.4, glare_spots=2, motion_blur=True)
        print(f"1280x720 with fog, glare and motion blur: {r['fps']:.1f} frames/s")


if __name__ == "__main__":
    main()
