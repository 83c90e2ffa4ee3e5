"""rig.spawn: the worker's signals are blocked across its fork, and the spawning
thread's mask is restored at once, whatever happens in between."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest

from rig import spawn as spawn_mod
from rig.spawn import boot, spawn

IGNORED = (signal.SIGINT, signal.SIGHUP, signal.SIGTERM)


def _mask() -> set[signal.Signals]:
    return signal.pthread_sigmask(signal.SIG_BLOCK, [])


@pytest.fixture
def ctrl_c_raises() -> Iterator[None]:
    """Python's own SIGINT handler (KeyboardInterrupt), whatever the runner set."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def test_a_ctrl_c_pending_when_the_mask_is_restored_kills_the_new_worker(
    monkeypatch: pytest.MonkeyPatch, ctrl_c_raises: None
) -> None:
    """A Ctrl-C that reaches the sweep while its worker forks is held (blocked) until
    the mask is restored, and its KeyboardInterrupt comes out of that restore, after
    the worker exists but before spawn() could hand it back. The worker ignores
    Ctrl-C, so nobody would ever end it: spawn must kill it before it raises."""
    started: list[subprocess.Popen[bytes]] = []
    real = subprocess.Popen

    class CtrlCDuringFork(real):  # type: ignore[misc, valid-type]
        def __init__(self, *a: object, **kw: object) -> None:
            super().__init__(*a, **kw)
            started.append(self)
            # a real SIGINT to the spawning thread, where spawn() has it blocked: it
            # stays pending until the mask is restored, as a Ctrl-C at that moment does
            signal.pthread_kill(threading.get_ident(), signal.SIGINT)

    monkeypatch.setattr(spawn_mod.subprocess, "Popen", CtrlCDuringFork)
    before = _mask()
    code = boot("import time; time.sleep(60)", IGNORED)
    try:
        with pytest.raises(KeyboardInterrupt):
            spawn([sys.executable, "-c", code], IGNORED)
        assert _mask() == before
        assert len(started) == 1
        proc = started[0]
        # gone, killed by spawn and reaped: not left sleeping with Ctrl-C ignored
        assert proc.poll() == -signal.SIGKILL
        with pytest.raises(ProcessLookupError):
            os.kill(proc.pid, 0)
    finally:
        for p in started:  # the old code's orphan, if it is one
            if p.poll() is None:
                p.kill()
                p.wait()


def test_a_worker_that_cannot_start_leaves_the_mask_as_it_was() -> None:
    before = _mask()
    with pytest.raises(FileNotFoundError):
        spawn(["/nonexistent/rig-worker"], IGNORED)
    assert _mask() == before


def test_the_worker_runs_with_its_signals_ignored_and_the_mask_is_restored() -> None:
    """The normal path: handed back alive, Ctrl-C does not end it (it ignores it once
    its first statements ran), and the spawning thread's mask is as it was."""
    before = _mask()
    code = boot(
        "import sys; sys.stdout.write('up\\n'); sys.stdout.flush(); sys.stdin.read()", IGNORED
    )
    proc = spawn(
        [sys.executable, "-c", code], IGNORED, stdin=subprocess.PIPE, stdout=subprocess.PIPE
    )
    try:
        assert _mask() == before
        assert proc.stdout is not None and proc.stdout.readline() == b"up\n"
        os.kill(proc.pid, signal.SIGINT)  # would end it with -2 or a traceback's 1
        assert proc.stdin is not None
        proc.stdin.close()
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
