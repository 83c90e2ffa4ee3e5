"""`python -m rig.twin --config RIG.toml [--dish NAME] [--truth FILE] [--port N]`

The twin world's server with its camera sensors, in a process of its own (so the
rendering never competes with the sweep's threads for one interpreter). `rig
emulate` starts it. It prints its `twin://` URL on one line when it listens,
then serves until SIGTERM/SIGINT or until its stdin reaches end of file (the
process that started it is gone).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rig.twin", description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True)
    p.add_argument("--dish", help="the dish in the twin world (default: the catalog's first)")
    p.add_argument("--truth", help="append each rendered frame's truth here (JSON lines)")
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--exit-on-stdin-eof", action="store_true")
    args = p.parse_args(argv)

    from rig.config import ConfigError, load_config
    from rig.robots.select import choose_robot
    from rig.twin.bus import TwinServer
    from rig.twin.world import LiveWorld

    try:
        cfg = load_config(args.config)
        dish = cfg.catalog.get(args.dish) if args.dish else cfg.catalog.dishes[0]
        robot = choose_robot(dish, cfg.robots)
    except (ConfigError, ValueError) as e:
        print(f"rig.twin: {e}", file=sys.stderr)
        return 2
    done = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, lambda *_: done.set())
    with contextlib.ExitStack() as stack:
        truth = (
            stack.enter_context(Path(args.truth).open("a", encoding="utf-8"))
            if args.truth
            else None
        )
        server = TwinServer(LiveWorld(cfg, dish, robot), port=args.port, truth=truth).start()
        stack.callback(server.close)
        if args.exit_on_stdin_eof:
            threading.Thread(target=_wait_eof, args=(done,), daemon=True).start()
        print(server.url, flush=True)
        while not done.wait(0.5):
            pass
    return 0


def _wait_eof(done: threading.Event) -> None:
    with contextlib.suppress(OSError):
        while os.read(0, 4096):
            pass
    done.set()


if __name__ == "__main__":
    raise SystemExit(main())
