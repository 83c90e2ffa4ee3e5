"""Where a pair's time goes: CPU milliseconds per pair in each stage of the worker's
job (rig.annotate.tasks.process_pair), and in the main process, one process (inline).

    .venv/bin/python benchmarks/bench_annotate_stages.py SESSION.mcap

CPU time (time.process_time around each stage), not wall time: it holds on a
loaded machine, where wall time is mostly other people's work.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from rig.annotate import frame_image, tasks  # noqa: E402
from rig.annotate.pipeline import Options, annotate  # noqa: E402

STAGES = (
    "seeds",
    "dish_silhouette",
    "_markers_in",
    "assign",
    "tight_box",
    "_checked_by_track",  # the track's second look at a doubtful box (tight_box counted in both)
    "row_features",
    "pyramid",
    "process_pair",
)


def _timed(f: Callable[..., Any], key: str, acc: collections.Counter[str]) -> Callable[..., Any]:
    def g(*a: Any, **k: Any) -> Any:
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[key] += time.process_time() - t

    return g


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("session", type=Path)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    acc: collections.Counter[str] = collections.Counter()
    fi = frame_image.FrameImage
    fi.reduced = _timed(fi.reduced, "decode", acc)  # type: ignore[method-assign]
    for name in STAGES:
        if hasattr(tasks, name):  # a stage an older tree does not have is left out
            setattr(tasks, name, _timed(getattr(tasks, name), name, acc))
    out = Path(tempfile.mkdtemp(prefix="bench_stages_")) / "ds"
    t0 = time.process_time()
    s = annotate([a.session], Options(out=out, workers=0))
    total = time.process_time() - t0
    shutil.rmtree(out.parent, ignore_errors=True)
    n = max(1, int(s["pairs_seen"]))
    pp = acc.pop("process_pair")
    print(
        f"CPU ms per pair ({n} pairs, one process): total {total / n * 1e3:.2f}; main process "
        f"{(total - pp) / n * 1e3:.2f}; the worker's job {pp / n * 1e3:.2f}, of which:"
    )
    for k, v in acc.most_common():
        print(f"  {k:16s} {v / n * 1e3:6.2f} ms  {v / pp * 100:5.1f} %")


if __name__ == "__main__":
    main()
