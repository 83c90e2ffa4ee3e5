"""The jog commands' exit path: SIGTERM and SIGHUP (a `kill`, a closed terminal or
SSH session) take the same path as Ctrl-C, so a robot still stops, the guide
holds and the tilt levels. Neither robot has a watchdog: a process that simply
died would leave it driving.

A signal inherited as ignored (`nohup`) stays ignored. Only the first signal
interrupts; later ones while the command is already
stopping are ignored, so a second Ctrl-C cannot cut the stop itself short (the
stop is bounded by the drivers' timeouts; `kill -9` remains for a wedged run).
"""

from __future__ import annotations

import functools
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")

SIGNALS = tuple(
    s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None
)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn the first SIGINT/SIGTERM/SIGHUP into KeyboardInterrupt; ignore the rest."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    fired = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal fired
        if fired:
            print(f"signal {signum} ignored: already stopping", file=sys.stderr)
            return
        fired = True
        raise KeyboardInterrupt

    # A signal the parent chose to ignore stays ignored (`nohup`, or SIGINT for a
    # background job of a script), as Python itself does for SIGINT.
    previous = {
        s: signal.signal(s, handler) for s in SIGNALS if signal.getsignal(s) != signal.SIG_IGN
    }
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def stopping_on_signals(f: Callable[P, R]) -> Callable[P, R]:
    """Decorator form, innermost under the click decorators."""

    @functools.wraps(f)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with stop_on_signals():
            return f(*args, **kwargs)

    return wrapper
