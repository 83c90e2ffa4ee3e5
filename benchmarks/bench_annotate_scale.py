"""Annotation of long sessions: time and peak memory at three session sizes, the linear
fit of each against pairs, and what they extrapolate to for a 1-hour session (30 fps:
54,000 pairs); then CPU use of one run over two sessions against one session.

    .venv/bin/python benchmarks/bench_annotate_scale.py                  # 300, 900, 2700 frames
    .venv/bin/python benchmarks/bench_annotate_scale.py --sizes 200,600,1800 --width 640 \
        --height 360

Each size is recorded with `rig sweep --sim`, then annotated by `rig annotate` as a
user runs it (2 worker processes, the default; its overlays post-pass included), one
command per size, so each peak is its own. Seconds are the command's wall time
(start-up included: the fit's intercept). Peak memory, with psutil: the largest of
50 ms samples of the proportional set size (PSS) summed over the command and its
workers (a page the forked workers share with the parent counts once in all); also,
as "rusage MB", the command's ru_maxrss from wait4 (the largest of it and its
workers) once per process: an upper bound counting shared pages in each. Figures
depend on the machine and its load: compare the sizes measured in one run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.simrig import sim_config  # noqa: E402

RIG = Path(sys.executable).parent / "rig"
HOUR_PAIRS = 54_000  # an hour at 30 fps, frames alternating white and UV


def record(work: Path, frames: int, width: int, height: int, dish: str) -> Path:
    out = work / f"s{frames}.mcap"
    if out.exists():  # --keep: recorded by an earlier run with the same settings
        return out
    cfg = sim_config(
        work / f"cfg{frames}",
        width,
        height,
        {"sim": {"noise_sigma": 2.0, "motion_blur": True, "seed": 7}, "camera": {}, "guide": {}},
    )
    cmd = [str(RIG), "sweep", "--sim", "--config", str(cfg), "--dish", dish]
    part = out.with_suffix(".part.mcap")  # renamed when whole, so --keep never reuses half
    cmd += ["--frames", str(frames), "--out", str(part), "--force"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"sweep failed: {p.stderr}")
    part.rename(out)
    return out


PIPELINE_ONLY = (
    "import sys; from pathlib import Path; from rig.annotate.pipeline import Options, annotate; "
    "annotate(sys.argv[3:], Options(out=Path(sys.argv[1]), workers=int(sys.argv[2])))"
)


def measure(sessions: list[Path], out: Path, workers: int, overlays: bool = True) -> dict[str, Any]:
    """`rig annotate` as a user runs it (its overlays post-pass included), or with
    overlays=False the annotation pipeline alone, timed and its memory sampled from
    outside."""
    if overlays:
        cmd = [str(RIG), "annotate", *map(str, sessions), "--out", str(out), "--quiet"]
        cmd += ["--workers", str(workers)]
    else:
        cmd = [sys.executable, "-c", PIPELINE_ONLY, str(out), str(workers), *map(str, sessions)]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, cwd=ROOT)
    peak = [0.0]
    stop = threading.Event()
    sampler: threading.Thread | None = None
    try:
        import psutil

        def pss(q: Any) -> int:
            # proportional set size: a page shared by n processes counts 1/n in each, so
            # the tree's sum is what it holds (forked workers share the parent's libraries)
            try:
                return int(q.memory_full_info().pss)
            except (AttributeError, psutil.AccessDenied):
                return int(q.memory_info().rss)

        def sample() -> None:
            proc = psutil.Process(p.pid)
            while not stop.is_set():
                try:
                    total = 0
                    for q in [proc, *proc.children(recursive=True)]:
                        with contextlib.suppress(psutil.Error):
                            total += pss(q)
                    peak[0] = max(peak[0], total / 2**20)
                except psutil.Error:
                    return
                stop.wait(0.05)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
    except ImportError:
        pass
    # wait4: this command's own resource use, its workers' included (they are reaped
    # by it), whatever else this script ran before
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    stop.set()
    if sampler is not None:
        sampler.join()
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed")
    s = json.loads((out / "summary.json").read_text())
    # ru_maxrss is the largest of the command and its reaped workers: an upper bound
    # of the tree is it once per process (shared pages counted in each)
    rusage_mb = ru.ru_maxrss / 1024 * (1 + workers)
    return {
        "pairs": s["pairs_seen"],
        "seconds": wall,
        "pipeline_s": s["timing"]["seconds"],
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "peak_mb": peak[0] if sampler is not None else rusage_mb,
        "peak_source": "PSS of the process tree" if sampler is not None else "ru_maxrss",
        "rusage_mb": rusage_mb,
    }


def fit(xs: list[float], ys: list[float]) -> tuple[float, float, float]:
    """Least squares y = a + b x: (a, b, largest residual as a fraction of y)."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
        (x - mx) ** 2 for x in xs
    )
    a = my - b * mx
    worst = max(abs(y - (a + b * x)) / y for x, y in zip(xs, ys, strict=True))
    return a, b, worst


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", default="300,900,2700", help="frames of the three sessions")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--dish", default="soup-bowl")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep (and reuse) sessions here")
    a = ap.parse_args()
    sizes = [int(x) for x in a.sizes.split(",")]
    work = a.keep or Path(tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    sessions = {}
    for n in sizes:
        t = time.perf_counter()
        sessions[n] = record(work, n, a.width, a.height, a.dish)
        print(f"recorded {n} frames at {a.width}x{a.height} in {time.perf_counter() - t:.1f} s")
    print(f"load average before annotating: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    rows = []
    head = ("frames", 7), ("pairs", 6), ("seconds", 8), ("pairs/s", 8), ("peak MB", 8)
    print("\n" + " ".join(f"{h:>{w}}" for h, w in head) + " rusage MB  pipeline s")
    for n in sizes:
        r = measure([sessions[n]], work / f"ds{n}", a.workers)
        rows.append(r)
        print(
            f"{n:7d} {r['pairs']:6d} {r['seconds']:8.2f} {r['pairs'] / r['seconds']:8.1f} "
            f"{r['peak_mb']:8.1f} {r['rusage_mb']:9.1f} {r['pipeline_s']:11.2f}"
        )
    xs = [float(r["pairs"]) for r in rows]
    a0, b0, w0 = fit(xs, [r["seconds"] for r in rows])
    a1, b1, w1 = fit(xs, [r["peak_mb"] for r in rows])
    print(
        f"\ntime = {a0:.2f} s + {1000 * b0:.2f} ms/pair (largest residual {100 * w0:.1f}% of the "
        f"measured time); a 1-hour session ({HOUR_PAIRS} pairs): {(a0 + b0 * HOUR_PAIRS) / 60:.1f} "
        "min on this machine now"
    )
    print(
        f"peak memory = {a1:.1f} MB + {1000 * b1:.3f} MB per 1000 pairs (largest residual "
        f"{100 * w1:.1f}%); a 1-hour session: {a1 + b1 * HOUR_PAIRS:.0f} MB (target <= 200 MB; "
        f"{rows[0]['peak_source']})"
    )
    # the same without the overlays post-pass: what the annotation itself holds
    alone = [measure([sessions[n]], work / f"dsp{n}", a.workers, overlays=False) for n in sizes]
    a2, b2, _ = fit(xs, [r["peak_mb"] for r in alone])
    print(
        "without the overlays post-pass, peak MB "
        + ", ".join(f"{r['peak_mb']:.1f}" for r in alone)
        + f": {a2:.1f} MB + {1000 * b2:.3f} MB per 1000 pairs; a 1-hour session: "
        f"{a2 + b2 * HOUR_PAIRS:.0f} MB"
    )
    # several sessions in one run: do the cores stay as busy as with one?
    one = measure([sessions[sizes[1]]], work / "ds_one", a.workers)
    two = measure([sessions[sizes[0]], sessions[sizes[1]]], work / "ds_two", a.workers)
    for name, r in (("one session", one), ("two sessions", two)):
        print(
            f"{name:>13}: {r['pairs']} pairs in {r['seconds']:.2f} s, CPU {r['cpu_s']:.2f} s = "
            f"{r['cpu_s'] / r['seconds']:.2f} cores busy, {r['pairs'] / r['seconds']:.1f} pairs/s"
        )
    print(
        f"two sessions / one: {two['cpu_s'] / two['seconds'] / (one['cpu_s'] / one['seconds']):.2f}"
        " of the cores' use, "
        f"{two['pairs'] / two['seconds'] / (one['pairs'] / one['seconds']):.2f} of the pairs/s"
    )
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if a.keep:
        print(f"sessions and datasets kept in {work}")


if __name__ == "__main__":
    main()
