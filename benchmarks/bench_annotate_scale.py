"""Annotation of long sessions: time and peak memory at three session sizes, the linear
fit of each against pairs, and what they extrapolate to for a 1-hour session (30 fps:
54,000 pairs); then how busy the cores are with 1, 2 and 4 sessions in one run.

    .venv/bin/python benchmarks/bench_annotate_scale.py                 # 900, 3600, 9000 frames
    .venv/bin/python benchmarks/bench_annotate_scale.py --sizes 300,900,2700 --keep /tmp/sc
    .venv/bin/python benchmarks/bench_annotate_scale.py --sizes 900,9000,108000 --sessions ""
                                  # an hour itself (~9 GB of disk): the fit overstates it

One session of `--base` frames is recorded with `rig sweep --sim`; the longer ones are
that session repeated through rig's SessionWriter (`repeat_session`: each copy's times
and seqs shifted on, so pairs, odometry and truth stay valid and alternate as before;
rendering an hour of frames would take longer than annotating it). Each size is then
annotated by `rig annotate` as a user runs it (2 worker processes, the default; the
overlays pass included), one command per size, so each peak is its own.

Seconds are the command's wall time (start-up included: the fit's intercept). Memory,
sampled every 50 ms over the command and its worker processes (psutil):
- "PSS MB": the proportional set size summed over the tree, the memory the run holds
  (a page the forked workers share with the parent counts once in all); "main" and
  "workers" split it at that peak, the main process and its workers together;
- "RSS sum": the resident set sizes summed, shared pages (the libraries OpenCV and
  numpy map in every process) counted once per process: an upper bound;
- "maxrss": ru_maxrss from wait4, the largest single process of the tree.
The verdict is on the PSS peak. Figures depend on the machine and its load: compare
the sizes measured in one run.
"""

from __future__ import annotations

import argparse
import base64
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

from rig.session import channels  # noqa: E402
from rig.session.frames import epoch_of  # noqa: E402
from rig.session.reader import SessionReader  # noqa: E402
from rig.session.writer import SessionWriter  # noqa: E402
from tests.simrig import sim_config  # noqa: E402

RIG = Path(sys.executable).parent / "rig"
HOUR_PAIRS = 54_000  # an hour at 30 fps, frames alternating white and UV
TARGET_MB = 200.0
_SEQ_TOPICS = {channels.IMAGE, channels.FRAME, channels.TRUTH, channels.TRACK}


def record(work: Path, frames: int, width: int, height: int, dish: str) -> Path:
    out = work / f"s{frames}_{width}x{height}_{dish}.mcap"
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


def repeat_session(src: Path, dst: Path, frames: int) -> Path:
    """`src` played again and again into `dst` until it holds `frames` images: each
    copy's times follow on one frame period after the last frame, its seqs after the
    last seq (images, frame records, truth, tracks), metadata as recorded."""
    if dst.exists():
        return dst
    meta = SessionReader(src).metadata()
    epoch = epoch_of(meta)
    ts, seqs = [], []
    for rec in SessionReader(src).records([channels.FRAME]):
        ts.append(float(rec.data["t"]))
        seqs.append(int(rec.data["seq"]))
    n = max(seqs) + 1
    span = (ts[-1] - ts[0]) * (1 + 1 / max(1, len(ts) - 1))  # one period past the last
    part = dst.with_suffix(".part.mcap")
    written, k = 0, 0
    with SessionWriter(part, epoch_ns=epoch) as w:
        for name, vals in meta.items():
            w.metadata(name, vals)
        while written < frames:
            dt, ds = k * span, k * n
            for rec in SessionReader(src).records(raw_image_data=True):
                d = rec.data
                t = (rec.log_time_ns - epoch) / 1e9 + dt
                if rec.topic in _SEQ_TOPICS and isinstance(d.get("seq"), int):
                    if d["seq"] + ds >= frames:
                        continue
                    d["seq"] += ds
                if rec.topic == channels.IMAGE:
                    w.write_image(t, d["seq"], base64.b64decode(d["data"]))
                    written += 1
                    continue
                for key in ("t", "frame_t"):
                    if isinstance(d.get(key), int | float):
                        d[key] += dt
                w.write(rec.topic, t, d)
            k += 1
    part.rename(dst)
    return dst


class TreeSampler:
    """Peak PSS and RSS summed over a process and its descendants, every `every` s; at
    the PSS peak, the process's own share (`main`) and its descendants' (`rest`)."""

    def __init__(self, pid: int, every: float = 0.05) -> None:
        self.pid, self.every = pid, every
        self.pss = 0.0
        self.rss = 0.0
        self.main = self.rest = 0.0
        self.ok = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> TreeSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        try:
            import psutil
        except ImportError:
            return
        try:
            proc = psutil.Process(self.pid)
        except psutil.Error:
            return
        while not self._stop.is_set():
            pss = rss = main = 0
            try:
                tree = [proc, *proc.children(recursive=True)]
            except psutil.Error:
                return
            for q in tree:
                with contextlib.suppress(psutil.Error):
                    full = q.memory_full_info()
                    pss += int(getattr(full, "pss", full.rss))
                    rss += int(full.rss)
                    if q.pid == self.pid:
                        main = int(getattr(full, "pss", full.rss))
            if pss / 2**20 > self.pss:
                self.main, self.rest = main / 2**20, (pss - main) / 2**20
            self.pss = max(self.pss, pss / 2**20)
            self.rss = max(self.rss, rss / 2**20)
            self.ok = True
            self._stop.wait(self.every)


def measure(sessions: list[Path], out: Path, workers: int) -> dict[str, Any]:
    """`rig annotate` as a user runs it, timed, its memory sampled from outside."""
    cmd = [str(RIG), "annotate", *map(str, sessions), "--out", str(out), "--quiet"]
    cmd += ["--workers", str(workers)]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, cwd=ROOT)
    with TreeSampler(p.pid) as mem:
        # wait4: this command's own resource use, its workers' included (it reaps them)
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(cmd)} failed")
    s = json.loads((out / "summary.json").read_text())
    return {
        "pairs": s["pairs_seen"],
        "kept": s["pairs_kept"],
        "seconds": wall,
        "pipeline_s": s["timing"]["seconds"],
        "cpu_s": ru.ru_utime + ru.ru_stime,
        "pss_mb": mem.pss if mem.ok else float("nan"),
        "main_mb": mem.main if mem.ok else float("nan"),
        "workers_mb": mem.rest if mem.ok else float("nan"),
        "rss_sum_mb": mem.rss if mem.ok else float("nan"),
        "maxrss_mb": ru.ru_maxrss / 1024,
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


def sizes_table(
    base: Path, sizes: list[int], work: Path, workers: int
) -> tuple[list[dict[str, Any]], list[str]]:
    """Annotate the base session repeated to each size; the rows and the printed lines."""
    lines = []
    rows = []
    head = "frames  pairs   kept  seconds  ms/pair   PSS MB (main workers)  RSS sum  maxrss"
    lines.append(head)
    print(head, flush=True)
    for n in sizes:
        ses = repeat_session(base, work / f"r{n}.mcap", n)
        r = measure([ses], work / f"ds{n}", workers)
        rows.append(r)
        line = (
            f"{n:6d} {r['pairs']:6d} {r['kept']:6d} {r['seconds']:8.1f} "
            f"{1000 * r['seconds'] / r['pairs']:8.2f} {r['pss_mb']:8.1f} "
            f"({r['main_mb']:5.1f} {r['workers_mb']:6.1f}) "
            f"{r['rss_sum_mb']:8.1f} {r['maxrss_mb']:7.1f}"
        )
        lines.append(line)
        print(line, flush=True)
    xs = [float(r["pairs"]) for r in rows]
    a0, b0, w0 = fit(xs, [r["seconds"] for r in rows])
    a1, b1, w1 = fit(xs, [r["pss_mb"] for r in rows])
    a2, b2, _ = fit(xs, [r["rss_sum_mb"] for r in rows])
    hour_s = a0 + b0 * HOUR_PAIRS
    hour_mb = a1 + b1 * HOUR_PAIRS
    out = [
        f"time = {a0:.2f} s + {1000 * b0:.2f} ms/pair (largest residual {100 * w0:.1f}% of the "
        f"measured time); a 1-hour session ({HOUR_PAIRS} pairs): {hour_s / 60:.1f} min on this "
        "machine now",
        f"PSS peak = {a1:.1f} MB + {1000 * b1:.3f} MB per 1000 pairs (largest residual "
        f"{100 * w1:.1f}%); a 1-hour session: {hour_mb:.0f} MB (target <= {TARGET_MB:.0f} MB)",
        f"RSS sum peak = {a2:.1f} MB + {1000 * b2:.3f} MB per 1000 pairs; a 1-hour session: "
        f"{a2 + b2 * HOUR_PAIRS:.0f} MB (shared libraries counted once per process)",
    ]
    linear = w0 <= 0.15
    flat = hour_mb <= TARGET_MB and max(r["pss_mb"] for r in rows) <= TARGET_MB
    out.append(
        "verdict: memory "
        + ("within" if flat else "NOT within")
        + f" {TARGET_MB:.0f} MB for an hour (PSS, extrapolated); time "
        + ("linear in pairs" if linear else "NOT linear in pairs (residual > 15%; noisy machine?)")
    )
    for line in out:
        print(line, flush=True)
    return rows, lines + out


def sessions_table(base: Path, work: Path, workers: int, counts: tuple[int, ...]) -> list[str]:
    """1, 2, 4 ... copies of the base session in one `rig annotate` call: cores busy."""
    lines = []
    one: dict[str, Any] | None = None
    for k in counts:
        copies = []
        for i in range(k):
            c = work / f"copy{i}.mcap"
            if not c.exists():
                os.link(base, c)  # the same bytes under another session name
            copies.append(c)
        r = measure(copies, work / f"ds_{k}sessions", workers)
        one = one or r
        busy = r["cpu_s"] / r["seconds"]
        rate = r["pairs"] / r["seconds"]
        line = (
            f"{k} session{'s' if k > 1 else ' '} in one run: {r['pairs']:5d} pairs in "
            f"{r['seconds']:6.1f} s, CPU {r['cpu_s']:6.1f} s = {busy:.2f} cores busy, "
            f"{rate:6.1f} pairs/s ({rate / (one['pairs'] / one['seconds']):.2f}x one session's)"
        )
        lines.append(line)
        print(line, flush=True)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", default="900,3600,9000", help="frames of the three sessions")
    ap.add_argument("--base", type=int, default=900, help="frames recorded (then repeated)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--dish", default="soup-bowl")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sessions", default="1,2,4", help="sessions per run for the CPU table")
    ap.add_argument("--keep", type=Path, default=None, help="keep (and reuse) sessions here")
    a = ap.parse_args()
    work = a.keep or Path(tempfile.mkdtemp(prefix="bench_scale_"))
    work.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    base = record(work, a.base, a.width, a.height, a.dish)
    print(f"recorded {a.base} frames at {a.width}x{a.height} in {time.perf_counter() - t:.1f} s")
    print(f"load average before annotating: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    sizes_table(base, [int(x) for x in a.sizes.split(",")], work, a.workers)
    if a.sessions:
        print()
        sessions_table(base, work, a.workers, tuple(int(x) for x in a.sessions.split(",")))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    if a.keep:
        print(f"sessions and datasets kept in {work}")
    else:
        import shutil

        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
