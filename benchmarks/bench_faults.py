"""Faults injected into real-time sweeps with the real drivers against emulators,
each in its own process (tests/faults/harness.py): what each fault did and how
fast the rig reacted. Times are CLOCK_MONOTONIC, shared by every process.

    python benchmarks/bench_faults.py            # every case (~3 min)
    python benchmarks/bench_faults.py --quick    # one per kind of fault

Columns: exit status; robot stop = from the fault to the first wheel stop the
robot emulator applied (for the robot's own faults the emulator that stopped is
a new one, so the time says when its link came back); outage / resume = from
the fault to those events in the session; frames = frames recorded before the
fault, and missing ones not accounted for by the sweep's own events.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.faults.harness import Outcome, render_camera, run_scenario

CASES = [
    ("epuck2", "sweep", "kill9"),
    ("khepera4", "sweep", "kill9"),
    ("epuck2", "sweep", "hup"),
    ("khepera4", "sweep", "term2"),
    ("epuck2", "robot", "kill"),
    ("epuck2", "robot", "freeze"),
    ("epuck2", "robot", "restart"),
    ("khepera4", "robot", "kill"),
    ("khepera4", "robot", "freeze"),
    ("khepera4", "robot", "restart"),
    ("epuck2", "guide", "kill"),
    ("epuck2", "guide", "freeze"),
    ("epuck2", "guide", "restart"),
    ("khepera4", "tilt", "kill"),
    ("khepera4", "tilt", "freeze"),
    ("khepera4", "tilt", "restart"),
]
QUICK = [CASES[0], CASES[3], CASES[6], CASES[11], CASES[15]]


def _event_after(o: Outcome, kind: str) -> str:
    e = next((e for e in o.events if e["kind"] == kind and e["t"] >= o.t_fault), None)
    return f"{e['t'] - o.t_fault:6.2f}" if e else "     -"


def _frames(o: Outcome) -> str:
    margin = 1.0 if o.fault == "kill9" else 0.0
    before = [f["seq"] for f in o.frames if f["t"] < o.t_fault - margin]
    if not before:
        return "none"
    return f"{len(before)} ({o.unaccounted_before(o.t_fault - margin)} unaccounted)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    header = f"{'robot':<9}{'target':<7}{'fault':<8}{'exit':>5}{'robot stop s':>13}"
    header += f"{'outage s':>9}{'resume s':>9}  frames before fault        guardian"
    print(header)
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        replay = render_camera(tmp / "camera")
        for i, (kind, target, fault) in enumerate(QUICK if args.quick else CASES):
            w = tmp / f"case{i}"
            w.mkdir()
            o = run_scenario(w, replay, kind, target, fault)
            stop = f"{o.stop_s:13.3f}" if o.stop_s is not None else f"{'never':>13}"
            g = next((r for r in o.guardian if r["step"] == "stop"), None)
            guardian = f"stop {'ok' if g['ok'] else 'FAILED'} {g['after_s']:.3f} s" if g else "-"
            print(
                f"{kind:<9}{target:<7}{fault:<8}{o.rc:>5}{stop}{_event_after(o, 'outage'):>9}"
                f"{_event_after(o, 'resume'):>9}  {_frames(o):<27}{guardian}",
                flush=True,
            )


if __name__ == "__main__":
    main()
