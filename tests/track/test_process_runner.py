"""The simulated sweep's tracker process keeps the inline runner's contract: the same
session bytes, errors reported on the capture thread, no process left behind."""

from __future__ import annotations

import numpy as np
import pytest

import rig.sweep.tracking as tracking
from rig.track.dish import DishFix, DishTracker
from rig.track.process import ProcessRunner, TrackerProcessError
from rig.track.runner import InlineRunner, TrackJob
from tests.sim.identity import compare_sessions, record
from tests.simrig import small_config

pytestmark = pytest.mark.skipif(not ProcessRunner.available(), reason="needs Unix sockets")


class FailingTracker(DishTracker):
    """Fails on the third frame it is given (a tracker bug)."""

    def follow(self, image: np.ndarray, *args: object, **kw: object) -> DishFix:
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls == 3:
            raise ValueError("the tracker's own bug")
        return DishFix.none()


def _job(seq: int, shape: tuple[int, int, int] = (90, 160, 3)) -> TrackJob:
    image = np.full(shape, seq % 256, np.uint8)
    return TrackJob(seq, seq / 30, image, 20.0, None, 400.0, 0.0, 0.0)


def test_a_session_is_the_same_bytes_as_with_the_inline_tracker(tmp_path, monkeypatch):
    config = small_config(tmp_path, width=320, height=180)
    a = record(config, "soup-bowl", 60, tmp_path / "process.mcap")
    monkeypatch.setattr(tracking, "_runner", lambda tracker, deterministic: InlineRunner(tracker))
    b = record(config, "soup-bowl", 60, tmp_path / "inline.mcap")
    c = compare_sessions(a.path, b.path)
    assert c.differences == []
    assert c.messages > 6 * 60


def test_results_come_at_the_next_take_and_frames_may_change_size():
    runner = ProcessRunner(DishTracker())
    try:
        assert runner.take() is None
        runner.submit(_job(1))
        first = runner.take()
        assert first is not None and first.seq == 1
        assert runner.take() is None  # taken once
        runner.submit(_job(2, (120, 200, 3)))  # a new buffer for a new size
        runner.submit(_job(3, (120, 200, 3)))  # an untaken result is replaced
        last = runner.take()
        assert last is not None and last.seq == 3
    finally:
        runner.close()
    assert runner._proc.poll() is not None


def test_a_tracker_error_reaches_the_capture_thread():
    runner = ProcessRunner(FailingTracker())
    try:
        for seq in (1, 2):
            runner.submit(_job(seq))
            assert runner.take() is not None
        runner.submit(_job(3))
        with pytest.raises(TrackerProcessError, match="the tracker's own bug"):
            runner.take()
    finally:
        runner.close()


def test_a_worker_that_died_is_an_error_not_a_hang():
    runner = ProcessRunner(DishTracker())
    try:
        runner.submit(_job(1))
        assert runner.take() is not None
        runner._proc.kill()
        runner._proc.wait()
        with pytest.raises(TrackerProcessError, match="ended"):
            runner.submit(_job(2))
            runner.take()
    finally:
        runner.close()


def test_simulated_sweeps_track_in_a_process_and_real_ones_in_a_thread():
    sim = tracking._runner(DishTracker(), deterministic=True)
    real = tracking._runner(DishTracker(), deterministic=False)
    try:
        assert isinstance(sim, ProcessRunner)
        assert not isinstance(real, ProcessRunner | InlineRunner)
    finally:
        sim.close()
        real.close()


def test_a_ctrl_c_while_the_worker_starts_does_not_kill_it(monkeypatch):
    """Sent the moment the worker is spawned, before its interpreter could set a
    handler: blocked until it ignores it (rig.spawn), so the tracker still answers."""
    import os
    import signal
    import subprocess

    real = subprocess.Popen

    class Signalled(real):  # type: ignore[misc, valid-type]
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            os.kill(self.pid, signal.SIGINT)

    monkeypatch.setattr(subprocess, "Popen", Signalled)
    runner = ProcessRunner(DishTracker())
    try:
        runner.submit(_job(1))
        result = runner.take()
        assert result is not None and result.seq == 1
    finally:
        runner.close()
