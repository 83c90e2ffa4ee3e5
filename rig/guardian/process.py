"""The guardian process itself (`python -m rig.guardian`).

Protocol on its stdin, whose only writer is the guarded process:
    line 1: the GuardSpec as JSON; it answers `ready` on stdout once armed
    `disarm`: the guarded process stopped the rig itself; exit doing nothing
    end of file without `disarm`: the guarded process is gone (or gave up): act.
SIGTERM means act now too. SIGINT and SIGHUP are ignored: it runs in its own
session, so neither Ctrl-C nor a closed terminal reaches it, and a stray one
must not take the safety net away.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import IO, Any

from rig.guardian.spec import GuardSpec
from rig.guardian.stops import Outcome, hold_guide, lights_off, stop_robot


class _Terminated(Exception):
    pass


def _on_term(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


def _preload(spec: GuardSpec) -> None:
    """Import what the stop needs now, so nothing is imported after the parent died."""
    import rig.guide.codec
    import rig.transport.fd
    import rig.transport.serialport
    import rig.transport.tcp

    kinds = {r.kind for r in spec.robots}
    if "epuck2" in kinds:
        import rig.robots.epuck2.driver
    if "khepera4" in kinds:
        import rig.robots.khepera4.session
    if any(r.url.startswith("ssh://") for r in spec.robots):
        import rig.transport.ssh
    if spec.lights is not None:
        import rig.lighting
        import rig.lighting.usbhub  # noqa: F401


class _Log:
    """JSON lines next to the session, each synced: the machine may be dying too."""

    def __init__(self, path: str | None, label: str) -> None:
        self.label = label
        self._f: IO[str] | None = None
        self._lock = threading.Lock()
        if path is not None:
            with contextlib.suppress(OSError):
                self._f = open(path, "a", encoding="utf-8")  # noqa: SIM115

    def write(self, rec: dict[str, Any]) -> None:
        with self._lock:
            if self._f is not None:
                with contextlib.suppress(OSError):
                    self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")
                    self._f.flush()
                    os.fsync(self._f.fileno())
            with contextlib.suppress(OSError, ValueError):
                print(f"rig guardian ({self.label}): {rec['message']}", file=sys.stderr)


def act(spec: GuardSpec, t_gone: float, log: _Log) -> bool:
    """Every step at once on its own thread (robots first in importance, none
    waiting for another); True when every step was confirmed."""
    deadline = t_gone + spec.give_up_s
    jobs: list[Callable[[], Outcome]] = [
        functools.partial(stop_robot, r, deadline) for r in spec.robots
    ]
    if spec.guide_url is not None:
        url = spec.guide_url
        jobs.append(lambda: hold_guide(url, deadline))
    if spec.lights is not None:
        lights = spec.lights
        jobs.append(lambda: lights_off(lights, deadline))
    results: list[Outcome] = []

    def run(job: Callable[[], Outcome]) -> None:
        out = job()
        t = time.monotonic()
        results.append(out)
        state = "confirmed" if out.ok else "FAILED"
        log.write(
            {
                "t": t,
                "wall": time.time(),
                "device": out.device,
                "step": out.step,
                "ok": out.ok,
                "after_s": round(t - t_gone, 4),
                "attempts": out.attempts,
                "message": f"{out.device} {out.step} {state} {t - t_gone:.3f} s after the "
                f"guarded process ended: {out.message}",
            }
        )

    threads = [threading.Thread(target=run, args=(j,), daemon=True) for j in jobs]
    for th in threads:
        th.start()
    for th in threads:
        th.join(spec.give_up_s + 5.0)
    return len(results) == len(jobs) and all(r.ok for r in results)


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_term)
    stdin = sys.stdin.buffer
    try:
        spec = GuardSpec.from_json(stdin.readline().decode())
        _preload(spec)
        print("ready", flush=True)
        line = stdin.readline()
        if line.strip() == b"disarm":
            return 0
        why = "its pipe closed" if not line else f"it sent {line[:40]!r}"
    except _Terminated:
        why = "SIGTERM"
    except (ValueError, TypeError, KeyError) as e:
        print(f"rig guardian: bad spec: {e}", file=sys.stderr)
        return 2
    t_gone = time.monotonic()
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # finish the stop once started
    log = _Log(spec.log_path, spec.label)
    log.write(
        {
            "t": t_gone,
            "wall": time.time(),
            "device": "rig",
            "step": "guard",
            "ok": True,
            "after_s": 0.0,
            "attempts": 0,
            "message": f"the guarded process ended ({why}): stopping the rig",
        }
    )
    return 0 if act(spec, t_gone, log) else 1
