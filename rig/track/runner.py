"""Running the tracker beside the capture loop, which never waits for it.

The loop hands each white frame to `submit` and takes the newest finished result
with `take` (None when there is none yet); both return at once.

- `ThreadRunner` (real rigs): one worker thread, a one-slot mailbox (latest wins:
  a frame still waiting when a newer one comes is dropped, counted in `skipped`).
  A result is taken at the first frame after it finished, whenever that is.
- `InlineRunner` (simulation): the same contract made deterministic. `submit`
  tracks the frame at once, on the capture thread, and `take` returns that
  result at the next frame: frame n's result is used at frame n + 1, exactly,
  which is also what the thread gives on a real rig (tracking takes a few ms,
  a frame period is 33 ms). Virtual time does not advance while it computes, so
  the session is the same bytes for the same seed and config.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rig.track.dish import DishFix, DishTracker


@dataclass(frozen=True)
class TrackJob:
    seq: int
    t_mid: float  # rig time the frame saw the dish (middle of its exposure)
    image: np.ndarray
    expected_radius_px: float
    predicted_px: tuple[float, float] | None  # where the pose estimate puts the dish
    camera_height_mm: float
    tilt_deg: float
    tilt_direction_deg: float  # platform frame
    principal_px: tuple[float, float] | None = None  # None: the image centre


@dataclass(frozen=True)
class TrackResult:
    seq: int
    t_mid: float
    fix: DishFix
    camera_height_mm: float
    tilt_deg: float
    tilt_direction_deg: float
    cpu_ms: float  # the tracker's CPU time for this frame (not recorded: not deterministic)


def run_job(tracker: DishTracker, job: TrackJob) -> TrackResult:
    c0 = time.thread_time()
    fix = tracker.follow(
        job.image, job.expected_radius_px, job.predicted_px, job.camera_height_mm, job.principal_px
    )
    ms = (time.thread_time() - c0) * 1e3
    return TrackResult(
        job.seq,
        job.t_mid,
        fix,
        job.camera_height_mm,
        job.tilt_deg,
        job.tilt_direction_deg,
        ms,
    )


class Runner(Protocol):
    def submit(self, job: TrackJob) -> None: ...

    def take(self) -> TrackResult | None: ...

    def close(self) -> None: ...


class InlineRunner:
    def __init__(self, tracker: DishTracker) -> None:
        self.tracker = tracker
        self._ready: TrackResult | None = None
        self.skipped = 0

    def submit(self, job: TrackJob) -> None:
        self._ready = run_job(self.tracker, job)

    def take(self) -> TrackResult | None:
        r, self._ready = self._ready, None
        return r

    def close(self) -> None:
        pass


class ThreadRunner:
    def __init__(self, tracker: DishTracker) -> None:
        self.tracker = tracker
        self._cond = threading.Condition()
        self._job: TrackJob | None = None
        self._done: TrackResult | None = None
        self._closed = False
        self.skipped = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="dish-tracker", daemon=True)
        self._thread.start()

    def submit(self, job: TrackJob) -> None:
        with self._cond:
            if self._job is not None:
                self.skipped += 1
            self._job = job
            self._cond.notify()

    def take(self) -> TrackResult | None:
        with self._cond:
            r, self._done = self._done, None
            return r

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=2.0)

    def _work(self) -> None:
        while True:
            with self._cond:
                while self._job is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                job, self._job = self._job, None
            assert job is not None
            try:
                result = run_job(self.tracker, job)
            except Exception as e:  # a tracker bug must not stop the capture: no fixes
                self.error = e
                continue
            with self._cond:
                self._done = result
