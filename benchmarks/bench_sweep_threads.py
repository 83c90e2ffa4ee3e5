"""Where the simulated sweep's CPU goes, thread by thread (Linux: /proc/self/task).

    .venv/bin/python benchmarks/bench_sweep_threads.py [--dish soup-bowl] [--frames 300]

Prints, for one sweep at the example's 1280x720, the start-up (opening the simulated
rig) and per thread the CPU per frame: the capture loop's own thread (rendering's
first share, the light labels), the render helper, the recorder's forwarding thread,
OpenCV's own workers, and the child processes: the dish tracker and the recorder
(JPEG, JSON, zstd; benchmarks/bench_sweep_stages.py splits them). The bound two
idle cores could give is max(loop thread, all threads and processes / 2) per frame:
on a loaded machine the wall clock says more about the neighbours than the sweep.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import load_config
from rig.rig import open_sim_rig
from rig.robots.select import choose_robot
from rig.sweep import run_sweep
from tests.simrig import EXAMPLE

_TICK = os.sysconf("SC_CLK_TCK")


class ThreadCpu:
    """Samples every thread's CPU time until stopped; the last sample of each is kept."""

    def __init__(self, every_s: float = 0.05) -> None:
        self.cpu: dict[tuple[str, int], float] = {}
        self._stop = threading.Event()
        self._every = every_s
        self._thread = threading.Thread(target=self._run, name="monitor", daemon=True)

    def _sample(self) -> None:
        names = {t.native_id: t.name for t in threading.enumerate()}
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue  # the thread ended between listing and reading
            name = names.get(int(tid), "native (OpenCV, BLAS)")
            if name.startswith("rig-render"):
                name = "rig-render"
            self.cpu[(name, int(tid))] = (int(fields[11]) + int(fields[12])) / _TICK

    def _run(self) -> None:
        while not self._stop.is_set():
            self._sample()
            time.sleep(self._every)

    def __enter__(self) -> ThreadCpu:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def by_name(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for (name, _), c in self.cpu.items():
            out[name] = out.get(name, 0.0) + c
        return out


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dish", default="soup-bowl")
    ap.add_argument("--frames", type=int, default=300)
    a = ap.parse_args()
    cfg = load_config(EXAMPLE)
    dish = cfg.catalog.get(a.dish)
    robot = choose_robot(dish, cfg.robots)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as td, ThreadCpu() as cpu:
        t0, c0 = time.perf_counter(), time.process_time()
        rig = open_sim_rig(cfg, dish, robot, use_tilt=True)
        t1, c1, l1 = time.perf_counter(), time.process_time(), time.thread_time()
        k1 = _children_cpu()
        try:
            run_sweep(rig, cfg, dish, robot, Path(td) / "s.mcap", frames=a.frames, sim=True)
        finally:
            t2, c2, l2 = time.perf_counter(), time.process_time(), time.thread_time()
            k2 = _children_cpu()  # the tracker's and recorder's processes ended with it
            rig.close()
        time.sleep(0.1)  # a last sample after the sweep's threads finished
    n = a.frames
    print(f"{a.dish}, {n} frames at {cfg.camera.width}x{cfg.camera.height}")
    print(
        f"start-up: opening the simulated rig {t1 - t0:.2f} s wall ({c1 - c0:.2f} s CPU; "
        "imports: python -X importtime -c 'import rig.cli.sweep')"
    )
    total = c2 - c1 + k2 - k1
    print(
        f"sweep: {t2 - t1:.2f} s wall = {n / (t2 - t1) / cfg.camera.fps:.2f}x real time, "
        f"{1e3 * total / n:.1f} ms CPU per frame (all threads and processes)"
    )
    threads = cpu.by_name()
    threads["MainThread"] = l2 - l1  # the capture loop: the sweep only, not the start-up
    threads["tracker + recorder processes"] = k2 - k1
    for name, c in sorted(threads.items(), key=lambda kv: -kv[1]):
        if name != "monitor":
            print(f"  {name:<24} {1e3 * c / n:6.2f} ms CPU per frame")
    bound = n / max(l2 - l1, total / 2) / cfg.camera.fps
    print(f"bound on two idle cores: {bound:.2f}x real time")
    load1 = os.getloadavg()[0]
    print(f"load {load0:.2f} before, {load1:.2f} after (1 min) on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
