"""A worker fork that fails while the process pool starts (the process limit, no
memory: fork's EAGAIN and ENOMEM): `rig annotate` ends at once with one line that says
so, the exporter's files are closed, and no worker forked before the failure is left,
in CliRunner and as a real subprocess."""

from __future__ import annotations

import contextlib
import errno
import multiprocessing
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from rig.annotate.export import Exporter
from rig.cli import main

# the second of the pool's forks fails, the first worker is up by then (with fork, the
# first submit forks every worker, one after the other)
FAILING_FORK = """
import errno, os, sys
_fork, _n = os.fork, [0]
def _failing():
    _n[0] += 1
    if _n[0] == 2:
        raise OSError(errno.EAGAIN, os.strerror(errno.EAGAIN))
    return _fork()
os.fork = _failing
from rig.cli import main
main(sys.argv[1:], prog_name="rig")
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def forked(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[list[int], list[BaseException]]]:
    """os.fork raises the exception put in the list (EAGAIN unless the test puts
    another) on its second call; the pids it made, killed at the end whatever the test
    found (a worker left running would also hold pytest's exit)."""
    monkeypatch.delenv("RIG_ANNOTATE_START", raising=False)  # fork, the default
    real = os.fork
    pids: list[int] = []
    error: list[BaseException] = []

    def failing() -> int:
        if len(pids) == 1:
            raise error[0] if error else OSError(errno.EAGAIN, os.strerror(errno.EAGAIN))
        pid = real()
        if pid:
            pids.append(pid)
        return pid

    monkeypatch.setattr(os, "fork", failing)
    try:
        yield pids, error
    finally:
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        multiprocessing.active_children()  # reaps them


def _running_in_group(pgid: int) -> list[str]:
    """The processes of a process group that still run: a zombie is not one (a worker
    ended while its own child ran leaves that child to PID 1, which in a container may
    never reap it)."""
    left = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:  # gone meanwhile
            continue
        comm_end = text.rindex(")")
        state, _ppid, group = text[comm_end + 2 :].split()[:3]
        if int(group) == pgid and state != "Z":
            left.append(text[: comm_end + 1])
    return left


def _no_staged_folder(parent: Path) -> None:
    assert [p.name for p in parent.iterdir() if p.name.startswith(".ds")] == []


def _annotate(
    session: Path, out: Path, monkeypatch: pytest.MonkeyPatch
) -> tuple[Result, list[Exporter]]:
    closed: list[Exporter] = []
    close = Exporter.close

    def spy(self: Exporter) -> None:
        closed.append(self)
        close(self)

    monkeypatch.setattr(Exporter, "close", spy)
    args = ["annotate", str(session), "--out", str(out), "--workers", "2", "--quiet"]
    return CliRunner().invoke(main, args), closed


def _ended_cleanly(
    r: Result, closed: list[Exporter], pids: list[int], out: Path, tmp_path: Path
) -> None:
    assert len(pids) == 1  # the failure came after one worker was up
    assert r.exit_code == 1, r.output
    assert len(closed) == 1 and closed[0].manifest._f.closed
    assert not _alive(pids[0])  # ended and reaped, not orphaned
    assert multiprocessing.active_children() == []
    assert not out.exists()
    _no_staged_folder(tmp_path)


def test_a_fork_that_fails_as_the_pool_starts_ends_the_run_cleanly(
    grasp_session: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    forked: tuple[list[int], list[BaseException]],
) -> None:
    out = tmp_path / "ds"
    r, closed = _annotate(grasp_session, out, monkeypatch)
    _ended_cleanly(r, closed, forked[0], out, tmp_path)
    assert isinstance(r.exception, SystemExit)  # click's error, no traceback
    assert "Error: could not start the 2 worker processes" in r.output
    assert "Resource temporarily unavailable" in r.output
    assert "Traceback" not in r.output


def test_a_ctrl_c_as_the_pool_starts_leaves_no_worker(
    grasp_session: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    forked: tuple[list[int], list[BaseException]],
) -> None:
    forked[1].append(KeyboardInterrupt())
    out = tmp_path / "ds"
    r, closed = _annotate(grasp_session, out, monkeypatch)
    _ended_cleanly(r, closed, forked[0], out, tmp_path)
    assert "Aborted!" in r.output  # click's answer to a Ctrl-C


def test_the_real_command_exits_and_leaves_no_worker(grasp_session: Path, tmp_path: Path) -> None:
    """A worker forked before the failure and never ended also holds the command's exit
    (multiprocessing joins its children then): it would never return."""
    out = tmp_path / "ds"
    env = {k: v for k, v in os.environ.items() if k != "RIG_ANNOTATE_START"}
    args = ["annotate", str(grasp_session), "--out", str(out), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(
        [sys.executable, "-c", FAILING_FORK, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its group is its own, so that what it leaves can be seen
    )
    try:
        _, stderr = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("rig annotate did not exit after a failed fork (a worker held it)")
    try:
        assert proc.returncode == 1, stderr
        assert "Error: could not start the 2 worker processes" in stderr
        assert "Traceback" not in stderr
        assert _running_in_group(proc.pid) == []  # no worker left behind
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert not out.exists()
    _no_staged_folder(tmp_path)
