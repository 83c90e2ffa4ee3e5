"""Detection dispatch: each pair becomes a `tasks.PairJob` for the worker pool, and
comes back as a `Detection`, the few fields of `tasks.PairOutput` the later stages read.

The pool is processes by default (fork, OpenCV single-threaded in the parent first),
threads or inline on request. Image payloads travel still base64-encoded; with
processes they go through a ring of shared-memory slots instead of the pipe.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from rig.annotate import tasks
from rig.annotate.boxes import Box
from rig.annotate.keypoints import K_NINE, Keypoints, RingScale
from rig.annotate.markers import ColourModel, MarkerLimits
from rig.annotate.pairing import Pair
from rig.annotate.source import CameraInfo, DishInfo, Frame

DEFAULT_HEIGHT_MM = 500.0  # camera height assumed when the session records none


class PayloadRing:
    """Shared-memory slots for the image payloads sent to worker processes: writing
    two ~150 KB payloads into a pipe per pair costs the main process about 0.8 ms
    (a fifth of its time); a copy into shared memory costs ~0.05 ms."""

    def __init__(self, slots: int, slot_bytes: int = 2 << 20) -> None:
        from multiprocessing import shared_memory

        self.slot_bytes = slot_bytes
        self.seg = shared_memory.SharedMemory(create=True, size=slots * slot_bytes)
        self.free = list(range(slots))

    def put(self, a: bytes, b: bytes) -> tuple[tuple[str, int, int, int], int] | None:
        if not self.free or len(a) + len(b) > self.slot_bytes:
            return None
        slot = self.free.pop()
        off = slot * self.slot_bytes
        buf = self.seg.buf
        assert buf is not None
        buf[off : off + len(a)] = a
        buf[off + len(a) : off + len(a) + len(b)] = b
        return (self.seg.name, off, len(a), len(b)), slot

    def release(self, slot: int | None) -> None:
        if slot is not None:
            self.free.append(slot)

    def close(self) -> None:
        try:
            self.seg.close()
        finally:
            self.seg.unlink()


class _Inline(Executor):
    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        f: Future[Any] = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:
            f.set_exception(e)
        return f


def make_executor(kind: str, workers: int) -> Executor:
    if kind == "inline" or workers <= 0:
        return _Inline()
    if kind == "thread":
        cv2.setNumThreads(1)
        return ThreadPoolExecutor(max_workers=workers)
    # fork is fastest to start, but a forked child inherits OpenCV's thread pool in a
    # broken state if the parent used it, and hangs on its first cv2 call: so the
    # parent goes single-threaded in OpenCV before forking (it does no image work of
    # its own worth threading). RIG_ANNOTATE_START=forkserver|spawn picks a clean start.
    import multiprocessing as mp

    method = os.environ.get("RIG_ANNOTATE_START", "fork")
    try:
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(["rig.annotate.tasks"])
    except ValueError:  # not on this platform
        ctx = mp.get_context("spawn")
    if ctx.get_start_method() == "fork":
        cv2.setNumThreads(1)
    return ProcessPoolExecutor(max_workers=workers, initializer=tasks.init_worker, mp_context=ctx)


def make_ring(ex: Executor, workers: int) -> PayloadRing | None:
    """Shared memory for process pools (RIG_ANNOTATE_SHM=0 turns it off)."""
    if isinstance(ex, ProcessPoolExecutor) and os.environ.get("RIG_ANNOTATE_SHM", "1") == "1":
        return PayloadRing(8 * max(1, workers) + 8)
    return None


@dataclass(frozen=True, eq=False)
class Detection:
    """What the later stages read of one pair's detection (a narrow view of
    tasks.PairOutput, so that the detector's record can change freely)."""

    error: str
    uv_features: np.ndarray | None
    white_features: np.ndarray | None
    keypoints: Keypoints | None
    n_markers: int
    tight_box: Box | None
    tight_reason: str  # why there is no tight box; "no seed" when none was tried
    thumb: np.ndarray | None
    thumb_scale: float

    @property
    def dish_centre(self) -> tuple[float, float] | None:
        """The dish's centre in the white frame (its outline's box), when found."""
        b = self.tight_box
        return None if b is None else ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)

    @classmethod
    def from_output(cls, r: tasks.PairOutput) -> Detection:
        return cls(
            error=r.error,
            uv_features=r.uv_features,
            white_features=r.white_features,
            keypoints=r.keypoints,
            n_markers=len(r.markers),
            tight_box=r.tight.box if r.tight is not None else None,
            tight_reason=r.tight.reason if r.tight is not None else "no seed",
            thumb=r.thumb,
            thumb_scale=r.thumb_scale,
        )


@dataclass(frozen=True, eq=False)
class InFlight:
    """A pair submitted to the pool, with what finalising it needs besides the result."""

    pair: Pair
    white: Frame
    uv: Frame
    fut: Future[tasks.PairOutput]
    camera_height_mm: float | None
    radius_px: float  # expected dish radius at this camera height
    from_image: bool  # the UV frame's light was already checked from its image
    slot: int | None = None  # shared-memory slot holding its payloads

    def done(self) -> bool:
        return self.fut.done()

    def detection(self) -> Detection:
        return Detection.from_output(self.fut.result())


@dataclass(frozen=True)
class JobMaker:
    """Builds the PairJob of one session's pairs: the models and the dish at the
    camera height of the white frame."""

    dish: DishInfo
    colour: ColourModel
    layout: str  # grasp | nine
    k: int
    tight: bool
    marker_radius_mm: float

    @classmethod
    def for_session(
        cls, dish: DishInfo, colour: ColourModel, pose: bool, tight: bool, marker_radius_mm: float
    ) -> JobMaker:
        layout = dish.keypoints if dish.keypoints in ("grasp", "nine") else "grasp"
        k = K_NINE if (pose or layout == "nine") else 1
        return cls(dish, colour, layout, k, tight, marker_radius_mm)

    def limits(self, cam: CameraInfo, h: float | None) -> MarkerLimits:
        # the markers sit between the platform and the dish top: allow both ends
        near = cam.fx / max(50.0, (h or DEFAULT_HEIGHT_MM) - 150.0)
        far = cam.fx / max(50.0, (h or DEFAULT_HEIGHT_MM))
        lo = MarkerLimits.for_scale(far, self.marker_radius_mm)
        hi = MarkerLimits.for_scale(near, self.marker_radius_mm)
        return MarkerLimits(
            lo.min_area * 0.5, hi.max_area, (lo.expected_area + hi.expected_area) / 2
        )

    def ring_scale(self, cam: CameraInfo, h: float | None) -> RingScale | None:
        if self.layout != "nine" or not h:
            return None
        d = self.dish
        pick_mm = d.pick_rim_diameter_mm or (d.top_diameter_mm or d.diameter_mm * 0.45) * 0.7
        return RingScale.from_dish(pick_mm / 2, d.diameter_mm / 2, cam.fx, h)

    def radius_px(self, cam: CameraInfo, h: float | None) -> float:
        return self.dish.diameter_mm / 2 * cam.fx / (h if h else DEFAULT_HEIGHT_MM)

    def job(self, cam: CameraInfo, h: float | None, uv: Frame, white: Frame) -> tasks.PairJob:
        return tasks.PairJob(
            uv_b64=uv.image_b64 or "",
            white_b64=white.image_b64 or "",
            width=cam.width,
            height=cam.height,
            colour=self.colour,
            limits=self.limits(cam, h),
            layout=self.layout,
            k=self.k,
            tight=self.tight,
            dish_radius_px=self.radius_px(cam, h),
            ring_scale=self.ring_scale(cam, h),
        )


def submit(
    ex: Executor,
    ring: PayloadRing | None,
    maker: JobMaker,
    cam: CameraInfo,
    h: float | None,
    pair: Pair,
    white: Frame,
    uv: Frame,
    from_image: bool,
) -> InFlight:
    job = maker.job(cam, h, uv, white)
    slot = None
    if ring is not None and isinstance(job.uv_b64, bytes) and isinstance(job.white_b64, bytes):
        placed = ring.put(job.uv_b64, job.white_b64)
        if placed is not None:
            job = replace(job, uv_b64=b"", white_b64=b"", shm=placed[0])
            slot = placed[1]
    fut = ex.submit(tasks.process_pair, job)
    return InFlight(pair, white, uv, fut, h, job.dish_radius_px, from_image, slot)
