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
    """The worker's `-c` program: ignore and unblock `ignored`, then run `code`."""
    nums = ", ".join(str(int(s)) for s in ignored)
    return (
        f"import signal as _s; _i = ({nums},); "
        "[_s.signal(n, _s.SIG_IGN) for n in _i]; _s.pthread_sigmask(_s.SIG_UNBLOCK, _i); " + code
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
