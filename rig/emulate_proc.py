"""One emulator in a process of its own, so faults can be injected from outside:
kill it, freeze it (SIGSTOP), restart it at the same address.

    python -m rig.emulate_proc epuck2 [--port P]              Wi-Fi packets on TCP
    python -m rig.emulate_proc khepera4 --link PATH           kh4server on a pty
    python -m rig.emulate_proc grbl --link PATH [--set N=VALUE ...] [--no-homing]

It prints the URL to open and serves until SIGTERM/SIGINT. A pty's path changes
with every pty, so `--link` keeps a stable symlink to it (as udev does for
/dev/rfcomm0 or a /dev/serial/by-id name): a restarted emulator is found at
the same URL. `--motion-log FILE` appends each wheel speed change of a robot
emulator as a JSON line {"t": monotonic s, "left": .., "right": ..}, which is
how the fault suite times a stop. `--twin twin://HOST:PORT` reports what the
emulator physically drives (a robot's wheel speeds, under `--name`; the guide's
carriage height) to the twin world of `rig emulate` (rig.twin).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import threading
from typing import IO, Any


class _LoggedChanges(list[Any]):
    """A robot model's change log that also appends each change to a file."""

    def __init__(self, out: IO[str]) -> None:
        super().__init__()
        self._out = out

    def append(self, change: Any) -> None:
        super().append(change)
        self._out.write(
            json.dumps({"t": change.t, "left": change.left, "right": change.right}) + "\n"
        )
        self._out.flush()


def _link(path: str, target: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    os.symlink(target, tmp)
    os.replace(tmp, path)


def serve(args: argparse.Namespace) -> tuple[str, Any]:
    log = open(args.motion_log, "a", encoding="utf-8") if args.motion_log else None  # noqa: SIM115
    twin = None
    if args.twin:
        from rig.twin.bus import TwinPublisher

        twin = TwinPublisher(args.twin)
    if args.kind == "epuck2":
        from rig.robots.epuck2.emulator import Epuck2Emulator, Epuck2Model

        model = Epuck2Model()
        if log is not None:
            model.speed_log = _LoggedChanges(log)
        if twin is not None:
            from rig.twin.feeds import feed_epuck2

            feed_epuck2(model, twin, args.name)
        emu: Any = Epuck2Emulator(model)
        return emu.serve_tcp("127.0.0.1", args.port), emu
    if args.kind == "khepera4":
        from rig.robots.khepera4.emulator import Kh4Emulator, Kh4Model

        kmodel = Kh4Model()
        if log is not None:
            kmodel.motor_log = _LoggedChanges(log)
        if twin is not None:
            from rig.twin.feeds import feed_khepera4

            feed_khepera4(kmodel, twin, args.name)
        emu = Kh4Emulator(kmodel)
        url = emu.serve_pty()
    else:
        from rig.guide.emulator import GrblEmulator

        settings = {132: args.travel, 112: args.rate}
        for item in args.set:
            number, _, value = item.partition("=")
            settings[int(number)] = float(value)
        if args.no_homing:
            settings.update({22: 0.0, 20: 0.0})
        start = -args.travel if args.no_homing else 0.0
        emu = GrblEmulator(settings, start_z_mm=start)
        if twin is not None:
            emu.on_position = twin.guide
        emu.start()
        url = emu.url
    if args.link:
        path, _, query = url.removeprefix("serial://").partition("?")
        _link(args.link, path)
        url = f"serial://{args.link}" + (f"?{query}" if query else "")
    return url, emu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=("epuck2", "khepera4", "grbl"))
    p.add_argument("--port", type=int, default=0, help="TCP port (epuck2; 0: any free one)")
    p.add_argument("--link", help="stable symlink to the pty (khepera4, grbl)")
    p.add_argument("--motion-log", help="append wheel speed changes here (robots)")
    p.add_argument("--twin", help="report to this twin world (twin://HOST:PORT of rig emulate)")
    p.add_argument("--name", default="robot", help="the robot's name in the config (--twin)")
    p.add_argument("--travel", type=float, default=300.0, help="GRBL $132, mm")
    p.add_argument("--rate", type=float, default=1380.0, help="GRBL $112, mm/min")
    p.add_argument("--no-homing", action="store_true", help="GRBL $22=0 $20=0")
    p.add_argument(
        "--set", action="append", default=[], metavar="N=VALUE", help="any GRBL $N setting"
    )
    args = p.parse_args(argv)
    done = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, lambda *_: done.set())
    url, emu = serve(args)
    print(url, flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        emu.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
