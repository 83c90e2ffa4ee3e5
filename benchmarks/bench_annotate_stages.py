"""Where a pair's time goes: CPU milliseconds per pair in each stage of the worker's
job (rig.annotate.tasks.process_pair), each JPEG decode by its size, and the main
process's stages (session reading, dispatch, finalising, export), then the post-pass
`rig annotate` runs after (report and overlays), one process (inline).

    .venv/bin/python benchmarks/bench_annotate_stages.py SESSION.mcap
    .venv/bin/python benchmarks/bench_annotate_stages.py SESSION.mcap --base main   # both trees

CPU time (time.process_time around each stage), not wall time: it holds on a
loaded machine, where wall time is mostly other people's work. With --base, REV is
exported with `git archive` and measured in the same run, first, then this tree.
"""

from __future__ import annotations

import argparse
import collections
import inspect
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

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
MAIN = ("session read", "dispatch", "finalise", "export", "report", "overlays")


def _timed(f: Callable[..., Any], key: str, acc: collections.Counter[str]) -> Callable[..., Any]:
    def g(*a: Any, **k: Any) -> Any:
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[key] += time.process_time() - t

    return g


def _timed_iter(f: Callable[..., Iterator[Any]], key: str, acc: collections.Counter[str]) -> Any:
    def g(*a: Any, **k: Any) -> Iterator[Any]:
        it = f(*a, **k)
        while True:
            t = time.process_time()
            try:
                x = next(it)
            except StopIteration:
                acc[key] += time.process_time() - t
                return
            acc[key] += time.process_time() - t
            yield x

    return g


def measure(session: Path) -> dict[str, Any]:
    """Stage CPU seconds of one inline annotation of `session` with the `rig` on sys.path."""
    import cv2

    from rig.annotate import dispatch, export, frame_image, pipeline, source, tasks
    from rig.annotate.overlays import write_overlays

    cv2.setNumThreads(1)
    acc: collections.Counter[str] = collections.Counter()
    decodes: collections.Counter[str] = collections.Counter()
    fi = frame_image.FrameImage
    reduced = fi.reduced

    def timed_reduced(self: Any, k: int) -> Any:
        fresh = k not in self._reduced
        t = time.process_time()
        try:
            return reduced(self, k)
        finally:
            dt = time.process_time() - t
            acc["decode"] += dt
            if fresh:
                acc[f"decode 1/{k}"] += dt
                decodes[f"1/{k}"] += 1

    fi.reduced = timed_reduced  # type: ignore[method-assign]
    for name in STAGES:
        if hasattr(tasks, name):  # a stage an older tree does not have is left out
            setattr(tasks, name, _timed(getattr(tasks, name), name, acc))
    source.FrameStream.__iter__ = _timed_iter(  # type: ignore[method-assign]
        source.FrameStream.__iter__, "session read", acc
    )
    dispatch.submit = _timed(dispatch.submit, "dispatch", acc)
    pipeline.submit = dispatch.submit
    pipeline.SessionRun._finalise = _timed(  # type: ignore[method-assign]
        pipeline.SessionRun._finalise, "finalise", acc
    )
    export.Exporter.keep = _timed(export.Exporter.keep, "export", acc)  # type: ignore[method-assign]
    export.Exporter.finish = _timed(export.Exporter.finish, "report", acc)  # type: ignore[method-assign]
    out = Path(tempfile.mkdtemp(prefix="bench_stages_")) / "ds"
    folded = "index_images" in inspect.signature(pipeline.Annotator).parameters
    t0 = time.process_time()
    if folded:  # the overlays' sources gathered by the annotation's pass (as rig annotate)
        ann = pipeline.Annotator(pipeline.Options(out=out, workers=0), index_images=True)
        s = ann.run([session])
        t = time.process_time()
        write_overlays(out, [session], indexes=ann.images)
    else:
        s = pipeline.annotate([session], pipeline.Options(out=out, workers=0))
        t = time.process_time()
        write_overlays(out, [session])
    acc["overlays"] += time.process_time() - t
    total = time.process_time() - t0
    shutil.rmtree(out.parent, ignore_errors=True)
    return {
        "pairs": int(s["pairs_seen"]),
        "total": total,
        "acc": dict(acc),
        "decodes": dict(decodes),
        "rig": str(Path(pipeline.__file__).parents[2]),
    }


def report(name: str, r: dict[str, Any]) -> None:
    n = max(1, r["pairs"])
    acc = dict(r["acc"])
    pp = acc.pop("process_pair", 0.0)
    ms = lambda v: v / n * 1e3  # noqa: E731
    main = r["total"] - pp
    print(
        f"{name} ({r['rig']}): CPU ms per pair ({n} pairs, one process): total "
        f"{ms(r['total']):.2f}; main process {ms(main):.2f}; the worker's job {ms(pp):.2f}"
    )
    print("  worker's job:")
    for k in (*STAGES[:-1], "decode"):
        v = acc.get(k, 0.0)
        print(f"    {k:16s} {ms(v):6.2f} ms  {100 * v / max(pp, 1e-9):5.1f} %")
    sizes = ", ".join(
        f"{k}: {r['decodes'][k[7:]] / n:.2f}/pair {ms(acc[k]):.2f} ms"
        for k in sorted(acc)
        if k.startswith("decode 1/")
    )
    print(f"    decodes by size  {sizes}")
    # dispatch, inline, runs the worker's job: what is left is building the job
    acc["dispatch"] = acc.get("dispatch", 0.0) - pp
    acc["finalise"] = acc.get("finalise", 0.0) - acc.get("export", 0.0)
    print("  main process:")
    rest = main
    for k in MAIN:
        v = acc.get(k, 0.0)
        rest -= v
        print(f"    {k:16s} {ms(v):6.2f} ms")
    print(f"    {'the rest':16s} {ms(rest):6.2f} ms  (start-up of the run, pairing, windows)")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("session", type=Path)
    ap.add_argument("--base", default=None, help="git revision measured first, in the same run")
    ap.add_argument("--tree", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    session = a.session.resolve()
    if a.tree is not None:  # a child measuring another tree: its rig first on sys.path
        sys.path.insert(0, str(a.tree))
        print(json.dumps(measure(session)))
        return
    sys.path.insert(0, str(ROOT))
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    if a.base:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_annotate_ab import export

        work = Path(tempfile.mkdtemp(prefix="bench_stages_base_"))
        tree = export(a.base, work)
        p = subprocess.run(
            [sys.executable, __file__, str(session), "--tree", str(tree)],
            capture_output=True,
            text=True,
            cwd=tree,
        )
        if p.returncode != 0:
            raise SystemExit(f"the base tree failed: {p.stderr}")
        base = json.loads(p.stdout.strip().splitlines()[-1])
        shutil.rmtree(work, ignore_errors=True)
        report(f"base {a.base}", base)
    this = measure(session)
    report("this tree", this)
    if a.base:
        b, t = base["total"] / base["pairs"], this["total"] / this["pairs"]
        print(f"this / base, CPU per pair: {t / b:.3f} (load average now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
