"""Before/after checks for the simulated rig's speed work: record the same sweep
with the renderer under test and with the specification renderer
(tests/sim/reference_render.py), or with another source tree of rig (a checkout of
an older commit), and compare every message of the two sessions, JPEG payloads
included, byte for byte.

Sessions are read with the `mcap` library alone, not with rig's reader, so the
comparison does not depend on the code it checks. Only the creation date differs
between two recordings of the same sweep, and the file's chunk boundaries (the
writer also flushes on wall time), so messages are compared, not file bytes.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader

from rig.config import load_config
from rig.rig import Rig, open_sim_rig
from rig.robots.select import choose_robot
from rig.sweep import run_sweep
from tests.sim.reference_render import SceneRenderer as _Reference

# metadata that differs between two recordings of the same sweep
VOLATILE_METADATA = {("rig.session", "created_utc")}


class ReferenceRenderer(_Reference):
    def prepare(self, row_weights: object, cam_h: float) -> None:
        pass  # the specification renders each frame whole, in render()

    def close(self) -> None:
        pass


def use_reference_renderer(rig: Rig) -> None:
    """Swap the world's renderer for the specification one, built with the same scene."""
    w = rig.sim
    cfg = w.cfg
    w.renderer.close()
    w.renderer = ReferenceRenderer(
        w.cam,
        cfg.arena,
        cfg.sim,
        w.dish,
        cfg.guide.height_at_zero_mm + cfg.guide.sweep_max_mm,
        w.seed,
    )


@dataclass(frozen=True)
class SweepRun:
    path: Path
    wall_s: float
    cpu_s: float  # the whole process, every thread, and its child processes (the tracker)
    frames: int
    loop_cpu_s: float = 0.0  # the capture loop's own thread (rendering runs in it)

    @property
    def bound_fps(self) -> float:
        """Frames/s two idle cores could give at most: neither the loop's thread nor
        the process's total CPU shared by 2 cores can take less time than this."""
        return self.frames / max(self.loop_cpu_s, self.cpu_s / 2)


def record(config: Path, dish: str, frames: int, out: Path, reference: bool = False) -> SweepRun:
    """One simulated sweep of `dish` (tilting where the robot can), timed from the
    first frame to the closed session."""
    cfg = load_config(config)
    d = cfg.catalog.get(dish)
    robot = choose_robot(d, cfg.robots)
    rig = open_sim_rig(cfg, d, robot, use_tilt=True)
    try:
        if reference:
            use_reference_renderer(rig)
        t0, c0, l0 = time.perf_counter(), time.process_time() + children_cpu(), time.thread_time()
        run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() + children_cpu() - c0
        loop = time.thread_time() - l0
    finally:
        rig.close()
    return SweepRun(out, wall, cpu, frames, loop)


def children_cpu() -> float:
    """CPU seconds of the child processes that ended (the sweep's tracker process)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


_RECORD_IN_TREE = """
import resource, sys, time
from pathlib import Path
from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.sweep import run_sweep
config, dish, frames, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), Path(sys.argv[4])
cfg = load_config(config)
d = cfg.catalog.get(dish)
robot = choose_robot(d, cfg.robots)
rig = open_sim_rig(cfg, d, robot, use_tilt=True)
def cpu():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ru.ru_utime + ru.ru_stime
t0, c0, l0 = time.perf_counter(), cpu(), time.thread_time()
run_sweep(rig, cfg, d, robot, out, frames=frames, sim=True)
print(time.perf_counter() - t0, cpu() - c0, time.thread_time() - l0)
rig.close()
"""


def record_with_tree(tree: Path, config: Path, dish: str, frames: int, out: Path) -> SweepRun:
    """The same sweep recorded by the rig package found in another source tree."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    res = subprocess.run(
        [sys.executable, "-c", _RECORD_IN_TREE, str(config), dish, str(frames), str(out)],
        env=env,
        cwd=tree,
        capture_output=True,
        text=True,
        check=False,
    )
    if res.returncode != 0:
        raise RuntimeError(f"sweep with the rig in {tree} failed:\n{res.stderr}")
    wall, cpu, loop = (float(x) for x in res.stdout.split()[-3:])
    return SweepRun(out, wall, cpu, frames, loop)


Message = tuple[str, int, int, int, bytes]  # topic, log time, publish time, sequence, data


def _messages(path: Path) -> tuple[list[Message], dict[str, dict[str, str]]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        msgs = [
            (ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
    with path.open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return msgs, meta


@dataclass(frozen=True)
class Comparison:
    messages: int
    images: int
    differences: list[str]

    @property
    def identical(self) -> bool:
        return not self.differences


def compare_sessions(a: Path, b: Path, limit: int = 10) -> Comparison:
    """Every message (topic, times, sequence, payload bytes) and every metadata value."""
    ma, meta_a = _messages(a)
    mb, meta_b = _messages(b)
    diffs: list[str] = []
    if len(ma) != len(mb):
        diffs.append(f"{len(ma)} messages against {len(mb)}")
    for i, (x, y) in enumerate(zip(ma, mb, strict=False)):
        if x != y and len(diffs) < limit:
            what = "payload" if x[:4] == y[:4] else "topic/time/sequence"
            diffs.append(f"message {i} ({x[0]} at {x[1]} ns): {what} differs")
    for name in sorted(set(meta_a) | set(meta_b)):
        ka, kb = meta_a.get(name, {}), meta_b.get(name, {})
        for key in sorted(set(ka) | set(kb)):
            if (name, key) not in VOLATILE_METADATA and ka.get(key) != kb.get(key):
                diffs.append(f"metadata {name}.{key} differs")
    images = sum(1 for m in ma if m[0] == "/camera/image")
    return Comparison(len(ma), images, diffs)
