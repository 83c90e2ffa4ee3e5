"""CPU per frame of each stage of the simulated sweep, for this tree and (optionally)
another one in the same run, so the before/after ratio holds on a loaded machine.

    .venv/bin/python benchmarks/bench_sweep_stages.py [--dish dinner-plate]
        [--frames 300] [--runs 1] [--baseline TREE]

Each sweep runs in a child interpreter with the tree's rig package first on its path;
the stages are timed there by wrapping the functions that do them (the package is not
changed): every wrapper adds the CPU time of its own thread (time.thread_time) spent
inside it, less that of the wrapped stages it calls, so each CPU second is counted
once. Row-parallel bands (rig.sim.parallel) and jobs the renderer hands its helper
thread are counted for the stage that started them, in whichever thread runs them.
Work in child processes (the dish tracker; the recorder, where it runs in one) is
counted from the child's own CPU time when it ends. "bound" is the × real time two
idle cores could give from these CPU times: max(capture thread, all CPU / 2).
The scene's random fields (sensor noise, fog, glare: ~0.2 s at 720p) are drawn on the
renderer's helper thread from the rig's opening on, overlapping the sweep's set-up, so
in a tree that does so they count in "untimed" (0.7 ms a frame of a 300-frame run),
where an older tree drew them before the timed sweep began.
--baseline TREE: `git worktree add /tmp/rig-main main`, say. Runs alternate.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (stage, "module:attribute path"); a path missing from a tree is skipped there
STAGES = [
    ("capture loop, other", "rig.sweep.loop:Capture.step"),
    ("light labels (row check)", "rig.sweep.steps:FrameLabeller.__call__"),
    ("tracking, loop side", "rig.sweep.tracking:Tracking.step"),
    ("camera, other", "rig.sim.devices:SimCamera.read"),
    ("render, other", "rig.sim.render:SceneRenderer.render"),
    ("projection + truth", "rig.sim.render:SceneRenderer.project"),
    ("projection + truth", "rig.sim.render:SceneRenderer.truth"),
    ("platform warp", "rig.sim.background:Platform.view"),
    ("rasterise", "rig.sim.shading:rasterise"),
    ("ink glow", "rig.sim.shading:ink_glow"),
    ("normals", "rig.sim.shading:surface"),
    ("shading", "rig.sim.shading:white_colour"),
    ("shading", "rig.sim.shading:dark_colour"),
    ("shading", "rig.sim.shading:uv_colour"),
    ("paste", "rig.sim.render:_paste"),
    ("paste", "rig.sim.render:_paste_blurred"),
    ("light blend", "rig.sim.render:_blend_rows"),
    ("sensor noise", "rig.sim.effects:SensorNoise.apply"),
    ("fog + glare", "rig.sim.effects:Fog.apply"),
    ("fog + glare", "rig.sim.effects:Glare.apply"),
    ("recorder: JPEG", "rig.session.recorder:Recorder._write"),
    ("recorder: JPEG", "rig.session.recorder:encode_jpeg"),
    ("recorder: json + mcap", "rig.session.writer:SessionWriter.write"),
    ("recorder: image msg + mcap", "rig.session.writer:SessionWriter.write_image"),
    ("recorder: zstd", "mcap.writer:zstandard.compress"),
]

_CHILD = r"""
import importlib, json, resource, sys, threading, time
from pathlib import Path
stages, (dish_name, frames, out) = json.loads(sys.argv[1]), sys.argv[2:5]
frames = int(frames)
cpu = {}
local = threading.local()
lock = threading.Lock()

def current():
    st = getattr(local, "stack", None)
    if st is None:
        st = local.stack = []
    return st

def timed(name, fn):
    def wrapper(*a, **k):
        st = current()
        st.append([name, 0.0])
        t0 = time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            dt = time.thread_time() - t0
            _, inner = st.pop()
            with lock:
                cpu[name] = cpu.get(name, 0.0) + dt - inner
            if st:
                st[-1][1] += dt
    wrapper.__wrapped__ = fn
    return wrapper

def carried(fn):
    # a band or job run for the stage that handed it out, on any thread
    st = current()
    name = st[-1][0] if st else None
    return fn if name is None else timed(name, fn)

for name, path in stages:
    mod, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(mod)
        *owner, last = attr.split(".")
        for part in owner:
            obj = getattr(obj, part)
        fn = getattr(obj, last)
    except (ImportError, AttributeError):
        continue
    setattr(obj, last, timed(name, fn))

if int(sys.argv[6]) > 0:
    import cv2
    cv2.setNumThreads(int(sys.argv[6]))

try:  # the recorder's own process: its CPU, reported when it closes
    import rig.session.process as rp

    _close = rp.RecorderProcess.close

    def close(self):
        _close(self)
        cpu["recorder process"] = cpu.get("recorder process", 0.0) + self.worker_cpu_s

    rp.RecorderProcess.close = close
except ImportError:
    pass

import rig.sim.parallel as par
_run, _submit = par.RowSplit.run, par.RowSplit.submit
par.RowSplit.run = lambda self, rows, fn: _run(self, rows, carried(fn))
par.RowSplit.submit = lambda self, fn: _submit(self, carried(fn))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.sweep import run_sweep
cfg = load_config(Path(sys.argv[5]))
d = cfg.catalog.get(dish_name)
robot = choose_robot(d, cfg.robots)
rig = open_sim_rig(cfg, d, robot, use_tilt=True)
def children():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime
t0, c0, k0, l0 = time.perf_counter(), time.process_time(), children(), time.thread_time()
run_sweep(rig, cfg, d, robot, Path(out), frames=frames, sim=True)
wall = time.perf_counter() - t0
proc, kids, loop = time.process_time() - c0, children() - k0, time.thread_time() - l0
rig.close()
cpu["tracker process"] = kids - cpu.get("recorder process", 0.0)
cpu["untimed (threads' rest)"] = proc - sum(v for k, v in cpu.items() if not k.endswith("process"))
print(json.dumps({"wall": wall, "cpu": proc + kids, "loop": loop, "stages": cpu}))
"""


def run_tree(
    tree: Path, dish: str, frames: int, out: Path, config: Path, cv_threads: int = 0
) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    args = [json.dumps(STAGES), dish, str(frames), str(out), str(config), str(cv_threads)]
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, *args],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=False,
    )
    if res.returncode != 0:
        raise SystemExit(f"sweep with the rig in {tree} failed:\n{res.stderr}")
    result: dict[str, object] = json.loads(res.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dish", default="dinner-plate")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--baseline", type=Path, help="source tree of another rig to compare with")
    ap.add_argument("--config", type=Path, default=ROOT / "examples" / "sim.toml")
    ap.add_argument(
        "--opencv-threads",
        type=int,
        default=0,
        help="also run this tree with cv2.setNumThreads(N) (a column of its own)",
    )
    a = ap.parse_args()
    trees = [("this", ROOT, 0)] + ([("baseline", a.baseline.resolve(), 0)] if a.baseline else [])
    if a.opencv_threads:
        trees.append((f"cv{a.opencv_threads}", ROOT, a.opencv_threads))
    runs: dict[str, list[dict[str, object]]] = {name: [] for name, _, _ in trees}
    print(f"load {os.getloadavg()[0]:.2f} (1 min) before, on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as td:
        for i in range(a.runs):
            for name, tree, cv in trees:
                out = Path(td) / f"{name}-{i}.mcap"
                runs[name].append(run_tree(tree, a.dish, a.frames, out, a.config.resolve(), cv))
                out.unlink()
    n, fps = a.frames, 30.0

    def med(name: str, key: str) -> float:
        return statistics.median(float(r[key]) for r in runs[name])  # type: ignore[arg-type]

    def stage(name: str, key: str) -> float:
        return statistics.median(
            float(r["stages"].get(key, 0.0))  # type: ignore[attr-defined]
            for r in runs[name]
        )

    keys = sorted(
        {k for rs in runs.values() for r in rs for k in r["stages"]},  # type: ignore[attr-defined]
        key=lambda k: -stage("this", k),
    )
    print(f"{a.dish}, {n} frames, median of {a.runs}; CPU ms per frame")
    print(f"{'stage':<36}" + "".join(f"{name:>10}" for name, _, _ in trees))
    for k in keys:
        print(f"{k:<36}" + "".join(f"{1e3 * stage(name, k) / n:10.2f}" for name, _, _ in trees))
    rows = [
        ("all CPU", lambda t: f"{1e3 * med(t, 'cpu') / n:10.2f}"),
        ("capture thread", lambda t: f"{1e3 * med(t, 'loop') / n:10.2f}"),
        (
            "bound x real time",
            lambda t: f"{n / max(med(t, 'loop'), med(t, 'cpu') / 2) / fps:10.2f}",
        ),
        ("wall x real time", lambda t: f"{n / med(t, 'wall') / fps:10.2f}"),
        ("cores (CPU / wall)", lambda t: f"{med(t, 'cpu') / med(t, 'wall'):10.2f}"),
    ]
    for label, fmt in rows:
        print(f"{label:<36}" + "".join(fmt(name) for name, _, _ in trees))
    print(f"load {os.getloadavg()[0]:.2f} (1 min) after")


if __name__ == "__main__":
    main()
