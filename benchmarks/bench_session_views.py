"""Views of a session: rig.session.read (DataFrames), rig export, the Foxglove
overlays written after annotation, and what the live view costs the capture.

    .venv/bin/python benchmarks/bench_session_views.py          # ~1 minute on 2 cores

Records a 1280x720 simulated session of 600 frames, then times each view; the
live-view cost is the ratio of capture rates with and without a (connected-less)
live view in one run. Figures depend on the machine and its load (printed).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rig.annotate.dedup import DedupConfig  # noqa: E402
from rig.annotate.overlays import write_overlays  # noqa: E402
from rig.annotate.pipeline import Options, annotate  # noqa: E402
from rig.cli.export import export_session  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.rig import open_sim_rig  # noqa: E402
from rig.robots.select import choose_robot  # noqa: E402
from rig.session.frames import read  # noqa: E402
from rig.sweep import run_sweep  # noqa: E402
from tests.simrig import sim_config  # noqa: E402

FRAMES = 600


def sweep(tmp: Path, name: str, live: object = None) -> tuple[Path, float]:
    cfg = load_config(sim_config(tmp / name, 1280, 720))
    d = cfg.catalog.get("soup-bowl")
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    out = tmp / f"{name}.mcap"
    t0 = time.perf_counter()
    try:
        run_sweep(rig, cfg, d, robot, out, frames=FRAMES, sim=True, live=live)  # type: ignore[arg-type]
    finally:
        rig.close()
    return out, time.perf_counter() - t0


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        # alternate plain and live runs, best of two each: the load here drifts
        plain: list[float] = []
        live_t: list[float] = []
        stats = ""
        session = tmp / "plain0.mcap"
        for k in range(2):
            _, t = sweep(tmp, f"plain{k}")
            plain.append(t)
            try:
                from rig.sweep.live import LiveView

                live = LiveView(port=0)
                live.start()
            except ImportError:
                continue
            _, t = sweep(tmp, f"live{k}", live)
            live.close(0.0)
            live_t.append(t)
            stats = live.stats.line()
        t_plain = min(plain)
        print(f"sweep {FRAMES} frames 1280x720: {FRAMES / t_plain:.1f} frames/s (no live view)")
        if live_t:
            t_live = min(live_t)
            print(
                f"sweep with --live (no viewer connected): {FRAMES / t_live:.1f} frames/s, "
                f"{t_plain / t_live:.2f} of the plain rate; {stats}"
            )
        else:
            print("live view: foxglove-sdk not installed, skipped")
        mb = session.stat().st_size / 1e6
        t0 = time.perf_counter()
        s = read(session)
        t = time.perf_counter() - t0
        print(
            f"rig.session.read: {t:.2f} s for {FRAMES} frames ({mb:.0f} MB), "
            f"{1e3 * t / FRAMES:.2f} ms/frame, {mb / t:.0f} MB/s"
        )
        t0 = time.perf_counter()
        read(session, images=True)
        t = time.perf_counter() - t0
        print(f"rig.session.read(images=True): {1e3 * t / FRAMES:.2f} ms/frame")
        for fmt in ("csv", "parquet"):
            t0 = time.perf_counter()
            try:
                export_session(session, fmt, tmp / fmt)
            except Exception as e:  # no pyarrow
                print(f"rig export --to {fmt}: skipped ({e})")
                continue
            print(f"rig export --to {fmt}: {time.perf_counter() - t0:.2f} s")
        out = tmp / "ds"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            annotate([session], Options(out=out, workers=2, dedup=DedupConfig(px=8.0)))
            t_ann = time.perf_counter() - t0
        t0 = time.perf_counter()
        (res,) = write_overlays(out, [session])
        t = time.perf_counter() - t0
        print(
            f"overlays: {t:.2f} s for {res.images} images / {res.pairs} pairs "
            f"({res.messages} messages, {res.path.stat().st_size / 1e3:.0f} kB), "
            f"{100 * t / t_ann:.0f} % of the annotation's {t_ann:.1f} s"
        )
        print(f"tables: {', '.join(f'{k} {len(v)}' for k, v in s.tables().items())}")


if __name__ == "__main__":
    main()
