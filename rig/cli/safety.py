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

import contextlib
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


class SignalStop:
    """The sweep's signal policy. SIGINT, SIGTERM and SIGHUP all ask for the same
    safe stop; the first one is remembered (its name goes into the messages and
    the session, its number into the exit status, 128 + n) and sets `event`,
    which the capture loop checks every frame. Nothing is raised once `deferred`
    is set, so no signal can interrupt the close halfway: the safe stop and the
    session's footer always complete. Before that (while the rig is opening)
    the first signal raises KeyboardInterrupt, and what opened is closed again.
    A signal inherited as ignored (`nohup`) stays ignored."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signum: int | None = None
        self.deferred = False
        self._previous: dict[int, object] = {}

    @property
    def name(self) -> str:
        return _signal_name(self.signum) if self.signum is not None else ""

    @property
    def exit_status(self) -> int:
        return 128 + self.signum if self.signum is not None else 0

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            _say(f"{_signal_name(signum)} ignored: already stopping safely")
            return
        self.signum = signum
        self.event.set()
        _say(f"{_signal_name(signum)}: stopping the rig safely")
        if not self.deferred:
            raise KeyboardInterrupt

    def __enter__(self) -> SignalStop:
        if threading.current_thread() is threading.main_thread():
            self._previous = {
                s: signal.signal(s, self._handler)
                for s in SIGNALS
                if signal.getsignal(s) != signal.SIG_IGN
            }
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)  # type: ignore[arg-type]


def _signal_name(signum: int) -> str:
    name = signal.Signals(signum).name
    return "Ctrl-C (SIGINT)" if signum == signal.SIGINT else name


def _say(text: str) -> None:
    """To stderr if there still is one (after SIGHUP the terminal may be gone)."""
    # RuntimeError: a write re-entered from the handler
    with contextlib.suppress(OSError, ValueError, RuntimeError):
        print(text, file=sys.stderr, flush=True)
