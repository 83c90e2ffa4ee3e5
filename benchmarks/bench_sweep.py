"""Wall-clock speed of the simulated sweep for every catalog dish, and proof that the
speed work changed no byte of what it records.

    .venv/bin/python benchmarks/bench_sweep.py [--frames 300] [--runs 3]
        [--width 1280 --height 720] [--baseline TREE]

For each dish of examples/dishes.toml (tilting where the robot can, the example's
noise, 30 fps camera): frames/s and × real time (median of --runs sweeps), CPU per
frame (all threads and the tracker's process, and the capture loop's own thread),
the cores it kept busy (CPU / wall), the × real time two idle
cores could give at most from those CPU times (a bound, for a loaded machine where
the wall clock says more about the neighbours), and the byte-identity check: the
same sweep recorded with the specification renderer (tests/sim/reference_render.py,
the renderer before it was optimised) and every message of the two sessions
compared, JPEG payloads included.

--baseline TREE also records each dish with the rig package of another source tree
(e.g. `git worktree add ../rig-main main`), alternating with this one run for run
so both see the same machine, and compares those sessions message for message too.
The machine's load is printed before and after: on a shared machine compare the
ratios of one run, not figures of different runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_catalog, load_config
from tests.sim.identity import SweepRun, compare_sessions, record, record_with_tree
from tests.simrig import EXAMPLE, small_config


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min) {five:.2f} (5 min) on {os.cpu_count()} cores"


def _median_fps(runs: list[SweepRun]) -> float:
    return statistics.median(r.frames / r.wall_s for r in runs)


def _cores(runs: list[SweepRun]) -> float:
    """CPU / wall: how many cores the sweep kept busy."""
    return statistics.median(r.cpu_s / r.wall_s for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--baseline", type=Path, help="source tree of another rig to compare with")
    ap.add_argument("--dish", action="append", help="only these dishes (default: all)")
    a = ap.parse_args()
    dishes = a.dish or [d.name for d in load_catalog(EXAMPLE.parent / "dishes.toml").dishes]
    print(f"simulated sweep, {a.frames} frames at {a.width}x{a.height}, median of {a.runs}")
    print(f"before: {_load()}")
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        config = small_config(tmp / "cfg", width=a.width, height=a.height)
        fps_camera = load_config(config).camera.fps
        head = (
            f"{'dish':<13} {'frames/s':>8} {'x real':>6} {'cpu ms/fr':>9} {'loop ms':>7} "
            f"{'cores':>5} {'bound x':>7} {'ref fr/s':>8} {'identical to reference':<28}"
        )
        if a.baseline:
            head += (
                f" {'base fr/s':>9} {'speed-up':>8} {'base cpu':>8} {'base loop':>9}"
                f" {'base cores':>10} {'base bound x':>12} identical to baseline"
            )
        print(head)
        for dish in dishes:
            cur: list[SweepRun] = []
            base: list[SweepRun] = []
            for i in range(a.runs):
                cur.append(record(config, dish, a.frames, tmp / f"{dish}-{i}.mcap"))
                if a.baseline:
                    out = tmp / f"{dish}-base-{i}.mcap"
                    base.append(record_with_tree(a.baseline, config, dish, a.frames, out))
            ref = record(config, dish, a.frames, tmp / f"{dish}-ref.mcap", reference=True)
            same = compare_sessions(cur[0].path, ref.path)
            fps = _median_fps(cur)
            cpu_ms = 1e3 * statistics.median(r.cpu_s / r.frames for r in cur)
            loop_ms = 1e3 * statistics.median(r.loop_cpu_s / r.frames for r in cur)
            bound = statistics.median(r.bound_fps for r in cur) / fps_camera
            verdict = (
                f"yes ({same.images} JPEGs, {same.messages} msgs)"
                if same.identical
                else f"NO: {same.differences[0]}"
            )
            line = (
                f"{dish:<13} {fps:8.1f} {fps / fps_camera:6.2f} {cpu_ms:9.1f} {loop_ms:7.1f} "
                f"{_cores(cur):5.2f} {bound:7.2f} {ref.frames / ref.wall_s:8.1f} {verdict:<28}"
            )
            if a.baseline:
                bfps = _median_fps(base)
                bsame = compare_sessions(cur[0].path, base[0].path)
                bverdict = "yes" if bsame.identical else f"NO: {bsame.differences[0]}"
                bbound = statistics.median(r.bound_fps for r in base) / fps_camera
                bcpu = 1e3 * statistics.median(r.cpu_s / r.frames for r in base)
                bloop = 1e3 * statistics.median(r.loop_cpu_s / r.frames for r in base)
                line += (
                    f" {bfps:9.1f} {fps / bfps:7.2f}x {bcpu:8.1f} {bloop:9.1f}"
                    f" {_cores(base):10.2f} {bbound:12.2f} {bverdict}"
                )
            print(line, flush=True)
            for r in cur + base + [ref]:
                r.path.unlink()
    print(f"after: {_load()}")


if __name__ == "__main__":
    main()
