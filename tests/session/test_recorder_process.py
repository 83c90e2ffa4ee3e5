"""The recorder's own process writes what the thread recorder writes, byte for byte
(checked with the mcap library alone), waits rather than drops when the worker is
behind, finishes the file when the capture process dies, and reports a worker that
ended as one clear error instead of hanging the capture loop."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.session import channels
from rig.session.process import RecorderProcess
from rig.session.recorder import Recorder, RecorderError
from rig.session.writer import SessionWriter

pytestmark = pytest.mark.skipif(not RecorderProcess.available(), reason="needs fd passing")

ROOT = Path(__file__).resolve().parents[2]


def _frames(n: int, shape: tuple[int, int, int] = (48, 64, 3)) -> list[np.ndarray]:
    rng = np.random.default_rng(5)
    return [rng.integers(0, 256, shape, np.uint8) for _ in range(n)]


def _feed(rec: Recorder | RecorderProcess, frames: list[np.ndarray]) -> None:
    rec.metadata("rig.session", {"sim": "true", "seed": "3"})
    for seq, img in enumerate(frames):
        t = seq / 30
        rec.message(channels.EVENT, t, {"t": t, "kind": "k", "message": f"frame {seq}"})
        rec.message(channels.FRAME, t, {"seq": seq, "t": t, "light": "white"})
        rec.image(seq, t, img)
    rec.close()


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with path.open("rb") as f:
        return [
            (ch.topic, m.log_time, m.sequence, m.data)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def test_the_process_records_the_thread_recorders_bytes(tmp_path: Path) -> None:
    frames = _frames(40)
    frames[7] = np.zeros((30, 20, 3), np.uint8)  # a frame of another size: sent whole
    thread = tmp_path / "thread.mcap"
    _feed(Recorder(SessionWriter(thread, profile="rig"), 90), frames)
    proc = tmp_path / "proc.mcap"
    rec = RecorderProcess(proc, 90, profile="rig", slots=3)  # fewer slots than frames
    _feed(rec, frames)
    assert rec.images == 40 and rec.bytes_images > 0
    a, b = _messages(thread), _messages(proc)
    assert len(a) == 3 * 40
    assert a == b


def test_epoch_comes_from_the_session_record(tmp_path: Path) -> None:
    rec = RecorderProcess(tmp_path / "s.mcap")
    try:
        rec.metadata("rig.session", {"sim": "true", "seed": "3"})
        w = SessionWriter(tmp_path / "t.mcap")
        w.metadata("rig.session", {"sim": "true", "seed": "3"})
        assert rec.epoch_ns == w.epoch_ns != 0
        w.close()
    finally:
        rec.close()


def test_an_unwritable_path_fails_at_once(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError, match="cannot record to"):
        RecorderProcess(blocker / "s.mcap")


def test_a_worker_that_ended_is_one_clear_error(tmp_path: Path) -> None:
    rec = RecorderProcess(tmp_path / "s.mcap", slots=2)
    rec.metadata("rig.session", {})
    os.kill(rec._proc.pid, signal.SIGKILL)
    rec._proc.wait()
    with pytest.raises(RecorderError, match=r"recording to .* failed"):
        for seq, img in enumerate(_frames(200)):
            rec.image(seq, seq / 30, img)
        rec.close()


def test_a_worker_that_dies_at_its_start_is_said_at_the_next_record(
    tmp_path: Path, monkeypatch
) -> None:
    from rig.session import process

    # the worker's interpreter fails before it opens the session (a broken install)
    monkeypatch.setattr(process, "_BOOT", "import sys; sys.exit(3)")
    rec = RecorderProcess(tmp_path / "s.mcap", slots=2)
    rec._proc.wait()
    with pytest.raises(RecorderError) as e:
        rec.message(channels.EVENT, 0.0, {"kind": "start"})
    assert "exit code 3" in str(e.value)
    assert str(e.value).count("failed") == 1  # one reason, not one wrapped in another
    with pytest.raises(RecorderError, match="the empty file was removed"):
        rec.close()
    assert not (tmp_path / "s.mcap").exists()  # no 0-byte file posing as a session


def test_a_recorder_whose_process_cannot_start_leaves_no_file(tmp_path: Path, monkeypatch) -> None:
    from rig.session import process

    def no_fork(*a: object, **k: object) -> None:
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(process, "spawn", no_fork)
    with pytest.raises(OSError, match=r"cannot record to .*could not start the recorder"):
        RecorderProcess(tmp_path / "s.mcap")
    assert not (tmp_path / "s.mcap").exists()


_DIES = """
import os, sys
import numpy as np
from rig.session.channels import EVENT
from rig.session.process import RecorderProcess
rec = RecorderProcess(sys.argv[1])
rec.metadata("rig.session", {})
for seq in range(10):
    rec.message(EVENT, seq / 30, {"t": seq / 30, "kind": "k", "message": str(seq)})
    rec.image(seq, seq / 30, np.full((32, 32, 3), seq, np.uint8))
rec._queue.put(("msg", EVENT, 1.0, {"t": 1.0, "kind": "k", "message": "last"}), True)
rec._thread.join(0.5)  # forwarded, not closed
os._exit(3)
"""


def _wait_for_footer(out: Path, tries: int) -> None:
    """Poll (0.1 s apart) until the worker has written the file's summary and footer."""
    for _ in range(tries):
        with out.open("rb") as f, contextlib.suppress(Exception):  # still being written
            if make_reader(f).get_summary() is not None:
                return
        time.sleep(0.1)
    raise AssertionError("the worker left the file without its footer")


def test_the_file_is_finished_when_the_capture_process_dies(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", _DIES, str(out)], env=env, timeout=60)
    assert res.returncode == 3
    _wait_for_footer(out, 100)  # the worker finishes the file after its parent went away
    msgs = _messages(out)
    assert sum(1 for m in msgs if m[0] == channels.IMAGE) == 10
    assert msgs[-1][3].endswith(b'"message":"last"}')


_DIES_MID_BATCH = """
import os, sys, time
import numpy as np
from rig.session.process import RecorderProcess
rec = RecorderProcess(sys.argv[1], slots=2)
rec.metadata("rig.session", {})
noise = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), np.uint8)
for seq in range(40):
    rec.image(seq, seq / 30, noise)  # slow to encode: the worker stays busy
time.sleep(0.3)  # some frames forwarded, the worker mid-batch
os._exit(3)
"""


def test_the_file_is_finished_when_the_capture_process_dies_mid_batch(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-c", _DIES_MID_BATCH, str(out)], env=env, timeout=60)
    assert res.returncode == 3
    _wait_for_footer(out, 300)  # the worker's replies now go nowhere; it must still finish
    assert 1 <= sum(1 for m in _messages(out) if m[0] == channels.IMAGE) <= 40


def test_signals_to_the_process_group_leave_the_worker_to_finish(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    rec = RecorderProcess(out)
    rec.metadata("rig.session", {"sim": "true", "seed": "3"})
    # (the worker sets its handlers before it answers the open, so they are in place)
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
        os.kill(rec._proc.pid, sig)
    for seq, img in enumerate(_frames(5)):
        rec.image(seq, seq / 30, img)
    rec.close()
    assert rec._proc.returncode == 0 and rec.images == 5
    assert len(_messages(out)) == 5


def test_signals_while_the_worker_starts_do_not_kill_it(tmp_path: Path, monkeypatch) -> None:
    """Ctrl-C, a hang-up or SIGTERM to the process group can come before the worker's
    interpreter has set its handlers (it takes a few hundred ms to import): sent the
    moment the worker is spawned, they must not end it (they are blocked until it
    ignores them)."""
    import rig.session.process as proc_mod

    real = proc_mod.subprocess.Popen

    class Signalled(real):  # type: ignore[misc, valid-type]
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
                os.kill(self.pid, sig)

    monkeypatch.setattr(proc_mod.subprocess, "Popen", Signalled)
    out = tmp_path / "s.mcap"
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    rec = RecorderProcess(out)
    assert signal.pthread_sigmask(signal.SIG_BLOCK, []) == mask  # ours as it was
    _feed(rec, _frames(3))
    assert rec._proc.returncode == 0 and rec.images == 3
    assert len(_messages(out)) == 3 * 3


def test_the_capture_process_does_not_wait_for_the_worker_to_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Its interpreter takes a quarter of a second to start: opening the recorder,
    sending the metadata and the first frames return meanwhile (the sweep sets up and
    renders), and everything sent before the worker ran is written."""
    import threading

    import rig.session.process as rp

    gate = tmp_path / "gate"
    # the worker's interpreter held before its program until the gate opens
    wait = f"iter(lambda: os.path.exists({str(gate)!r}), True)"
    hold = f"import os, time; [time.sleep(0.01) for _ in {wait}]; "
    boot = rp._BOOT.replace("import sys; root", hold + "import sys; root")
    monkeypatch.setattr(rp, "_BOOT", boot)
    out = tmp_path / "s.mcap"
    made: list[RecorderProcess] = []

    def start() -> None:
        rec = RecorderProcess(out, slots=2)
        rec.metadata("rig.session", {"sim": "true", "seed": "3"})
        for seq, img in enumerate(_frames(2)):
            rec.message(channels.FRAME, seq / 30, {"seq": seq})
            rec.image(seq, seq / 30, img)
        made.append(rec)

    t = threading.Thread(target=start, daemon=True)
    t.start()
    t.join(30.0)  # a bound, not a speed: before, this waited until the gate opened
    returned = not t.is_alive()
    gate.write_text("open")
    t.join()
    assert returned, "the recorder waited for its worker's interpreter"
    rec = made[0]
    assert rec.epoch_ns != 0
    rec.close()
    assert rec.images == 2
    assert [m[0] for m in _messages(out)] == [channels.FRAME, channels.IMAGE] * 2
