"""Annotation throughput of this tree against another git revision, in one run.

    .venv/bin/python benchmarks/bench_annotate_ab.py --base main          # 6 runs each
    .venv/bin/python benchmarks/bench_annotate_ab.py --base HEAD~3 --frames 600 --runs 4
    .venv/bin/python benchmarks/bench_annotate_ab.py --base main --cli --session s.mcap --runs 3

Records bench_annotate.py's main session (1280x720, soup bowl, noise, blur,
hidden ink), exports REV with `git archive` to a temporary folder, then annotates
the session alternately with each tree (2 worker processes, COCO on, as
bench_annotate.py does), in alternating order. Prints pairs/s per run and the CPU
seconds each run used (main process and workers): on a loaded machine wall time
is mostly other people's work, CPU time is this code's. Then the accuracy of both
trees against the simulator's truth on three sessions (the README's main job, and
two other dishes on other backgrounds) and the deltas.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_annotate as bench  # noqa: E402

RUN = """
import json, shutil, sys
from pathlib import Path
import rig
from rig.annotate.pipeline import Options, annotate
out = Path(sys.argv[2])
shutil.rmtree(out, ignore_errors=True)
s = annotate([Path(sys.argv[1])], Options(out=out, workers=2, executor="process", coco=True))
a = s["accuracy"]
print(json.dumps({"pairs_per_s": s["timing"]["pairs_per_s"], "rig": rig.__file__,
                  "grasp": a["grasp_error_px"], "iou": a["box_iou"],
                  "order": a["keypoints"]["order_accuracy"], "kept": s["pairs_kept"]}))
"""

# the README's main job and two other dishes on other backgrounds
SESSIONS = (
    ("readme (soup-bowl, examples/sim.toml)", None, "soup-bowl"),
    (
        "sauce-dish, rack background",
        {"background": "rack", "noise_sigma": 2.0, "seed": 11},
        "sauce-dish",
    ),
    (
        "rice-bowl, black background",
        {"background": "black", "motion_blur": True, "seed": 12},
        "rice-bowl",
    ),
)


def export(rev: str, dest: Path) -> Path:
    tar = dest / "base.tar"
    with tar.open("wb") as f:
        subprocess.run(["git", "archive", rev], cwd=ROOT, stdout=f, check=True)
    tree = dest / "base"
    with tarfile.open(tar) as t:
        t.extractall(tree, filter="data")
    return tree


CLI_RUN = """
import json, runpy, sys
from pathlib import Path
import rig
out = Path(sys.argv[2])
sys.argv = ["rig", "annotate", sys.argv[1], "--out", str(out), "--quiet"]
try:
    runpy.run_module("rig.cli", run_name="__main__")
except SystemExit as e:
    if e.code:
        raise
s = json.loads((out / "summary.json").read_text())
print(json.dumps({"pairs": s["pairs_seen"], "rig": rig.__file__}))
"""


def one_cli(tree: Path, session: Path, out: Path) -> tuple[float, float, float]:
    """`rig annotate SESSION --out OUT` as the README runs it (start-up, the overlays and
    the report included): (pairs/s over its wall time, wall s, CPU s with its workers)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", CLI_RUN, str(session), str(out)],
        cwd=tree,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t  # the interpreter's start-up too, as a user waits
    if p.returncode != 0:
        raise SystemExit(f"rig annotate failed in {tree}: {p.stderr}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    d = json.loads(p.stdout.strip().splitlines()[-1])
    if not str(d["rig"]).startswith(str(tree)):
        raise SystemExit(f"{tree}: imported rig from {d['rig']}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return d["pairs"] / wall, wall, cpu


def one(tree: Path, session: Path, out: Path) -> tuple[float, float, dict[str, Any]]:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # run from the tree's folder: its `rig` comes first on sys.path
    p = subprocess.run(
        [sys.executable, "-c", RUN, str(session), str(out)],
        cwd=tree,
        capture_output=True,
        text=True,
    )
    if p.returncode != 0:
        raise SystemExit(f"annotate failed in {tree}: {p.stderr}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    d = json.loads(p.stdout.strip().splitlines()[-1])
    if not str(d["rig"]).startswith(str(tree)):
        raise SystemExit(f"{tree}: imported rig from {d['rig']}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return float(d["pairs_per_s"]), cpu, d


def _acc(d: dict[str, Any]) -> dict[str, float]:
    g, b = d["grasp"], d["iou"]
    out = {"grasp median px": g["median"], "grasp p99 px": g["p99"]}
    if b.get("n"):
        out["box IoU p1"] = b["p1"] if "p1" in b else b["min"]
        out["box IoU median"] = b["median"]
    out["kp order"] = float(d["order"] or 0.0)
    out["kept"] = float(d["kept"])
    return out


def accuracy(trees: dict[str, Path], work: Path, frames: int) -> None:
    """Accuracy of both trees on the same sessions, and the deltas (this - base)."""
    print(
        "\naccuracy, this - base, on the same sessions (issue 11: grasp within 0.02 px, box "
        "IoU within 0.005)"
    )
    for i, (name, sim, dish) in enumerate(SESSIONS):
        folder = work / f"acc{i}"
        if sim is None:
            cfg = ROOT / "examples" / "sim.toml"
        else:
            cfg = bench.config(folder, 1280, 720, sim)
        session, _ = bench.sweep(cfg, dish, frames, folder / "session.mcap")
        res = {k: _acc(one(t, session, folder / f"ds_{k}")[2]) for k, t in trees.items()}
        print(f"  {name}, {frames} frames:")
        for key, vb in res["base"].items():
            vt = res["this"].get(key, float("nan"))
            print(f"    {key:15s} base {vb:9.4f}  this {vt:9.4f}  delta {vt - vb:+.4f}")


def cli(trees: dict[str, Path], session: Path, work: Path, runs: int) -> None:
    got: dict[str, list[tuple[float, float, float]]] = {"base": [], "this": []}
    print(f"`rig annotate {session.name} --out DIR` (2 process workers), alternating trees")
    for i in range(runs):
        for name in ("base", "this") if i % 2 == 0 else ("this", "base"):
            load = os.getloadavg()[0]
            r = one_cli(trees[name], session, work / f"cli_{name}" / "ds")
            got[name].append(r)
            print(
                f"  {name:4s} {r[0]:6.1f} pairs/s, wall {r[1]:6.2f} s, CPU {r[2]:6.2f} s"
                f"   (load average {load:.2f})"
            )
    med = {k: [statistics.median(x[j] for x in v) for j in range(3)] for k, v in got.items()}
    for name, (pps, wall, c) in med.items():
        print(f"{name:4s}: median {pps:.1f} pairs/s, wall {wall:.2f} s, CPU {c:.2f} s")
    print(
        f"this / base: wall {med['this'][1] / med['base'][1]:.3f}, CPU "
        f"{med['this'][2] / med['base'][2]:.3f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--base", required=True, help="git revision to compare with")
    ap.add_argument("--frames", type=int, default=1200)
    ap.add_argument("--runs", type=int, default=6, help="runs per tree")
    ap.add_argument(
        "--accuracy-frames", type=int, default=900, help="frames of each accuracy session (0: none)"
    )
    ap.add_argument("--session", type=Path, default=None, help="annotate this session instead")
    ap.add_argument(
        "--cli",
        action="store_true",
        help="time the `rig annotate` command itself (start-up, report and overlays included)",
    )
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_annotate_ab_"))
    cfg = bench.config(
        work / "main",
        1280,
        720,
        {"noise_sigma": 2.0, "motion_blur": True, "hide_ink_fraction": 0.2, "seed": 7},
    )
    if a.session is not None:
        session = a.session.resolve()
    else:
        session, _ = bench.sweep(cfg, "soup-bowl", a.frames, work / "main" / "session.mcap")
    trees = {"base": export(a.base, work), "this": ROOT}
    if a.cli:
        cli(trees, session, work, a.runs)
        return
    speed: dict[str, list[float]] = {"base": [], "this": []}
    cpu: dict[str, list[float]] = {"base": [], "this": []}
    what = f"session {session}" if a.session is not None else f"{a.frames} frames at 1280x720"
    print(f"{what}; base = {a.base}")
    for i in range(a.runs):
        for name in ("base", "this") if i % 2 == 0 else ("this", "base"):
            load = os.getloadavg()[0]
            pps, c, _ = one(trees[name], session, work / f"ds_{name}")
            speed[name].append(pps)
            cpu[name].append(c)
            print(f"  {name:4s} {pps:6.1f} pairs/s, {c:6.2f} CPU s   (load average {load:.2f})")
    for name in ("base", "this"):
        print(
            f"{name:4s}: pairs/s median {statistics.median(speed[name]):.1f}, best "
            f"{max(speed[name]):.1f}; CPU s median {statistics.median(cpu[name]):.2f}"
        )
    print(
        "this / base: pairs/s median "
        f"{statistics.median(speed['this']) / statistics.median(speed['base']):.3f}, best "
        f"{max(speed['this']) / max(speed['base']):.3f}; CPU per run "
        f"{statistics.median(cpu['this']) / statistics.median(cpu['base']):.3f}"
    )
    if a.accuracy_frames:
        accuracy(trees, work, a.accuracy_frames)


if __name__ == "__main__":
    main()
