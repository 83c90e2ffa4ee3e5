"""A worker booted by rig.spawn ends without the interpreter's teardown once its
program returns (the sweep waits for that exit), and still says everything it wrote
and fails the usual way."""

from __future__ import annotations

import signal
import subprocess
import sys

from rig.spawn import boot, spawn

_ATEXIT = "import atexit; atexit.register(lambda: print('teardown', flush=True)); "


def _run(code: str) -> subprocess.CompletedProcess[bytes]:
    proc = spawn(
        [sys.executable, "-c", boot(_ATEXIT + code, (signal.SIGINT,))],
        (signal.SIGINT,),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_a_finished_worker_exits_without_teardown_but_flushed() -> None:
    res = _run("import sys; sys.stdout.write('done'); sys.stderr.write('said')")
    assert res.returncode == 0
    assert res.stdout == b"done"  # written, unflushed, still delivered; no teardown ran
    assert res.stderr == b"said"


def test_a_failing_worker_still_reports_and_fails() -> None:
    res = _run("raise RuntimeError('broken')")
    assert res.returncode == 1
    assert b"RuntimeError: broken" in res.stderr
    assert b"teardown" in res.stdout  # the ordinary exit, handlers and all
