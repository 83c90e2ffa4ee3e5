"""The emulated rig's twin camera in real time: frame rate delivered against the
rate asked for, per resolution, and what rendering costs the twin world's
process (its CPU time over the wall time, from /proc), then one closed-loop
sweep through the real drivers: how far the sweep's tracker (/track/dish) is
from the twin truth.

    python benchmarks/bench_twin.py              # 320x180, 640x360, 1280x720 at 30 fps
    python benchmarks/bench_twin.py --quick      # 320x180 only

On a shared machine the figures move with the load (printed first): compare
the rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.clock import SystemClock
from rig.config import load_config
from rig.emulate import EmulatedRig, rewrite_urls
from rig.rig import open_device, open_real_rig
from rig.robots.select import choose_robot
from rig.session import SessionReader
from rig.session import channels as ch
from rig.sweep import run_sweep
from rig.twin.bus import TwinLink
from tests.simrig import small_config


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def camera_rate(tmp: Path, width: int, height: int, frames: int = 90) -> str:
    cfg = load_config(small_config(tmp, width, height))
    with EmulatedRig(cfg, tmp) as em:
        path = tmp / "e.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        ecfg = load_config(path)
        cam = open_device("camera", ecfg.camera, SystemClock())
        try:
            for _ in range(5):
                cam.read()
            pid = em.pids["camera.url"]
            c0, t0 = _cpu_s(pid), time.monotonic()
            seqs = [cam.read().seq for _ in range(frames)]
            wall, cpu = time.monotonic() - t0, _cpu_s(pid) - c0
            link = TwinLink(ecfg.camera.url)
            stats = link.ask({"op": "stats"})["cameras"][0]
            link.close()
        finally:
            cam.close()
    render_ms = 1e3 * stats["render_s"] / max(1, stats["rendered"])
    return (
        f"{width}x{height}: {frames / wall:5.1f} fps delivered of {ecfg.camera.fps:g} asked, "
        f"{seqs[-1] - seqs[0] + 1 - frames} lost; twin process {100 * cpu / wall:3.0f} % of a "
        f"core, {1e3 * cpu / frames:4.1f} ms CPU/frame, render {render_ms:4.1f} ms wall/frame"
    )


def closed_loop(tmp: Path, seconds: float = 4.0) -> str:
    cfg = load_config(small_config(tmp))
    truth_path = tmp / "truth.jsonl"
    with EmulatedRig(cfg, tmp, dish="soup-bowl", truth=truth_path) as em:
        path = tmp / "e.toml"
        path.write_text(rewrite_urls(cfg.raw_toml, em.urls, catalog=cfg.catalog.path))
        ecfg = load_config(path)
        dish = ecfg.catalog.get("soup-bowl")
        robot = choose_robot(dish, ecfg.robots)
        rig = open_real_rig(ecfg, robot, use_tilt=True)
        out = tmp / "s.mcap"
        try:
            run_sweep(rig, ecfg, dish, robot, out, seconds=seconds)
        finally:
            rig.close()
    truth = {}
    for line in truth_path.read_text().splitlines():
        d = json.loads(line)
        truth[d["t"]] = d
    half = (ecfg.camera.exposure_ms + ecfg.camera.readout_ms) / 2e3
    r = SessionReader(out)
    frames = r.topics_present().get(ch.IMAGE, 0)
    err, found, tracked = [], 0, 0
    for m in r.records([ch.TRACK]):
        tracked += 1
        d = m.data
        if not d["found"]:
            continue
        found += 1
        t0 = d["frame_t"] - half
        tr = truth[min(truth, key=lambda t, t0=t0: abs(t - t0))]
        (u, v), (tu, tv) = d["centre_px"], tr["centre_px"]
        err.append(((u - tu) ** 2 + (v - tv) ** 2) ** 0.5)
    p90 = sorted(err)[int(0.9 * (len(err) - 1))] if err else float("nan")
    return (
        f"closed loop, {seconds:g} s sweep at 320x180/30 fps: {frames} frames recorded, "
        f"{found}/{tracked} white frames tracked; /track/dish vs truth centre: median "
        f"{statistics.median(err) if err else float('nan'):.2f} px, 90th pct {p90:.2f} px"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sizes = [(320, 180)] if args.quick else [(320, 180), (640, 360), (1280, 720)]
    for w, h in sizes:
        with tempfile.TemporaryDirectory() as td:
            print(camera_rate(Path(td), w, h))
    with tempfile.TemporaryDirectory() as td:
        print(closed_loop(Path(td)))


if __name__ == "__main__":
    main()
