"""Worker interpreters that the signals they ignore cannot kill while they start.

A worker sharing the sweep's process group gets its Ctrl-C, a terminal's hang-up and
a SIGTERM to the group, and relies on the sweep's own handlers to end it through its
socket. Setting its handlers takes the worker's interpreter a few hundred ms (its
imports), and a signal in that window ended it: the session's recorder or the
tracker gone before the sweep began. So the signals are blocked in the spawning
thread across the fork (the mask survives exec), and the worker's first statements,
before any import, ignore them and only then unblock them: one that came meanwhile
was pending, and is discarded by the ignore. The spawning thread's mask is restored
at once; a signal meant for the sweep in that instant is delivered then, not lost.
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Sequence
from typing import Any


def boot(code: str, ignored: Sequence[signal.Signals]) -> str:
    """The worker's `-c` program: ignore and unblock `ignored`, then run `code`.

    When `code` returns, the worker has finished its work (the recorder's file is
    closed and synced) and the sweep waits for it to exit: it flushes its standard
    streams and exits at once, without the interpreter's teardown of NumPy, OpenCV and
    the rest, which took 50 ms a worker on an idle machine and several times that on a
    busy one, paid at the end of every sweep. An exception in `code` still ends it
    the usual way (traceback, exit status 1)."""
    nums = ", ".join(str(int(s)) for s in ignored)
    return (
        f"import signal as _s; _i = ({nums},); "
        "[_s.signal(n, _s.SIG_IGN) for n in _i]; _s.pthread_sigmask(_s.SIG_UNBLOCK, _i); "
        + code
        + "; import os as _o, sys as _y; "
        + "[f.flush() for f in (_y.stdout, _y.stderr) if f]; _o._exit(0)"
    )


def spawn(
    args: Sequence[str], ignored: Sequence[signal.Signals], **popen: Any
) -> subprocess.Popen[bytes]:
    """subprocess.Popen(args, **popen) with `ignored` blocked in the child from its
    start (its program must be `boot`'s, which unblocks them once ignored)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, ignored)
    try:
        proc = subprocess.Popen(list(args), **popen)
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
        raise
    try:
        # unblocking runs a pending handler here: one that raises (Python's default
        # KeyboardInterrupt) must not orphan a worker that ignores the signal
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    return proc
