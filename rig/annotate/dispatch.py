"""Detection dispatch: each pair becomes a `tasks.PairJob` for the worker pool, and
comes back as a `Detection`, the few fields of `tasks.PairOutput` the later stages read.

The pool is processes by default (fork, OpenCV single-threaded in the parent first),
threads or inline on request, or a Dask distributed cluster (`--executor dask`).
Image payloads travel still base64-encoded; with processes they go through a ring
of shared-memory slots instead of the pipe; to a Dask cluster only where they lie
in the session file goes, and each worker reads them itself (rig.annotate.fetch).
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from rig.annotate import fetch, tasks
from rig.annotate.boxes import Box, rim_radius_range
from rig.annotate.heap import keep_freed_memory
from rig.annotate.keypoints import K_NINE, Keypoints, RingScale
from rig.annotate.markers import ColourModel, MarkerLimits
from rig.annotate.pairing import Pair
from rig.annotate.source import AnnotateError, CameraInfo, DishInfo, Frame

DEFAULT_HEIGHT_MM = 500.0  # camera height assumed when the session records none
# the dish and its markers stand between the platform and this far above it (a plate on
# the tilt platform of a Khepera: its rim ~103 mm up, its top ~127 mm): the marker sizes
# and the silhouette's size range both allow the whole span
DISH_SPAN_MM = 150.0


class PayloadRing:
    """Shared-memory slots for the image payloads sent to worker processes: writing
    two ~150 KB payloads into a pipe per pair costs the main process about 0.8 ms
    (a fifth of its time); a copy into shared memory costs ~0.05 ms.

    Forked workers get an anonymous shared map made before they fork (`inherited`);
    others a named segment, which multiprocessing's resource tracker (a process of its
    own) unlinks should this process die."""

    def __init__(self, slots: int, slot_bytes: int = 2 << 20, inherited: bool = False) -> None:
        self.slot_bytes = slot_bytes
        self.free = list(range(slots))
        self.seg: Any = None
        self.map: mmap.mmap | None = None
        if inherited:
            self.map = mmap.mmap(-1, slots * slot_bytes)  # MAP_SHARED | MAP_ANONYMOUS
            fetch.inherit_map(id(self), self.map)
        else:
            from multiprocessing import shared_memory

            self.seg = shared_memory.SharedMemory(create=True, size=slots * slot_bytes)

    def put(self, a: bytes, b: bytes) -> tuple[fetch.ImageFetch, int] | None:
        if not self.free or len(a) + len(b) > self.slot_bytes:
            return None
        slot = self.free.pop()
        off = slot * self.slot_bytes
        buf = self.map if self.map is not None else self.seg.buf
        assert buf is not None
        buf[off : off + len(a)] = a
        buf[off + len(a) : off + len(a) + len(b)] = b
        if self.map is not None:
            return fetch.InheritedImages(id(self), off, (len(a), len(b))), slot
        return fetch.SharedImages(self.seg.name, off, (len(a), len(b))), slot

    def pair(
        self, session: str, uv: Frame, white: Frame
    ) -> tuple[fetch.ImageFetch | None, int | None]:
        a, b = uv.image_b64, white.image_b64
        if isinstance(a, bytes) and isinstance(b, bytes):
            placed = self.put(a, b)
            if placed is not None:
                return placed
        return None, None

    def frame(self, session: str, fr: Frame) -> fetch.ImageFetch | None:
        return None  # single frames are rare (unlabelled ones): through the pipe

    def release(self, slot: int | None) -> None:
        if slot is not None:
            self.free.append(slot)

    def close(self) -> None:
        if self.map is not None:
            fetch.forget_map(id(self))
            self.map.close()
            return
        try:
            self.seg.close()
        finally:
            self.seg.unlink()


class Payloads(Protocol):
    """How a job's images reach its worker: None from pair()/frame() means in the job
    itself; otherwise the fetch the job carries (with a slot to release, or None)."""

    def pair(
        self, session: str, uv: Frame, white: Frame
    ) -> tuple[fetch.ImageFetch | None, int | None]: ...

    def frame(self, session: str, fr: Frame) -> fetch.ImageFetch | None: ...

    def release(self, slot: int | None) -> None: ...

    def close(self) -> None: ...


class InJob:
    """The payloads in the job (inline, threads, or processes without shared memory)."""

    def pair(
        self, session: str, uv: Frame, white: Frame
    ) -> tuple[fetch.ImageFetch | None, int | None]:
        return None, None

    def frame(self, session: str, fr: Frame) -> fetch.ImageFetch | None:
        return None

    def release(self, slot: int | None) -> None:
        pass

    def close(self) -> None:
        pass


class FromSession(InJob):
    """Workers read the images from the session file (a shared filesystem): the job
    carries the file's absolute path and where each image message lies in it."""

    def __init__(self) -> None:
        self._paths: dict[str, str] = {}

    def _path(self, session: str) -> str:
        p = self._paths.get(session)
        if p is None:
            p = self._paths[session] = str(Path(session).resolve())
        return p

    def pair(
        self, session: str, uv: Frame, white: Frame
    ) -> tuple[fetch.ImageFetch | None, int | None]:
        if uv.image_pos is None or white.image_pos is None:
            return None, None  # not read from a file: send the bytes
        return fetch.SessionImages(self._path(session), (uv.image_pos, white.image_pos)), None

    def frame(self, session: str, fr: Frame) -> fetch.ImageFetch | None:
        if fr.image_pos is None:
            return None
        return fetch.SessionImages(self._path(session), (fr.image_pos,))


class DaskExecutor(Executor):
    """A Dask distributed cluster through its concurrent.futures executor."""

    def __init__(self, scheduler: str) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise AnnotateError(
                "--executor dask needs Dask's distributed scheduler: pip install 'rig[dask]'"
            ) from None
        try:
            # the connect timeout is Dask's own setting (distributed.comm.timeouts.connect)
            self.client = Client(scheduler, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise AnnotateError(
                f"cannot reach the Dask scheduler at {scheduler} ({type(e).__name__}: {e}); is "
                "`dask scheduler` running there and the port open?"
            ) from None
        self.threads = max(1, sum(self.client.nthreads().values()))
        self._ex = self.client.get_executor(pure=False)

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        f: Future[Any] = self._ex.submit(fn, *args, **kwargs)
        return f

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        try:
            self._ex.shutdown(wait=wait and not cancel_futures)
        finally:
            self.client.close()


class _Inline(Executor):
    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        f: Future[Any] = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:
            f.set_exception(e)
        return f


def make_executor(kind: str, workers: int, scheduler: str | None = None) -> Executor:
    if kind in ("inline", "thread") or (kind != "dask" and workers <= 0):
        # the pair work runs in this process. Worker processes set it for themselves
        # (tasks.init_worker): the main process, which only reads, pairs and writes,
        # would keep up to the trim threshold of freed session chunks resident
        keep_freed_memory()
    if kind == "dask":
        if not scheduler:
            raise AnnotateError("--executor dask needs --scheduler ADDRESS (tcp://HOST:8786)")
        return DaskExecutor(scheduler)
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
        # what numpy imports lazily on a worker's first pair (default_rng for the box
        # stage's triples, np.median's NaN check), imported before forking: the workers
        # share these pages with the main process instead of each holding a copy
        import numpy.ma
        import numpy.random  # noqa: F401
    return _ProcessPool(workers, ctx)


class _ProcessPool(ProcessPoolExecutor):
    """The worker processes, knowing whether they fork and whether they have yet (what
    an anonymous shared map made in this process reaches: PayloadRing)."""

    def __init__(self, workers: int, ctx: Any) -> None:
        super().__init__(max_workers=workers, initializer=tasks.init_worker, mp_context=ctx)
        self.forks = ctx.get_start_method() == "fork"
        self.started = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        self.started = True  # with fork, the first submit starts every worker
        return super().submit(fn, *args, **kwargs)


def make_payloads(ex: Executor, workers: int) -> Payloads:
    """Shared memory for process pools (RIG_ANNOTATE_SHM=0 turns it off), the session
    file for a cluster, the job itself otherwise."""
    if isinstance(ex, DaskExecutor):
        return FromSession()
    if isinstance(ex, ProcessPoolExecutor) and os.environ.get("RIG_ANNOTATE_SHM", "1") == "1":
        inherited = isinstance(ex, _ProcessPool) and ex.forks and not ex.started
        return PayloadRing(8 * max(1, workers) + 8, inherited=inherited)
    return InJob()


def slots(ex: Executor, workers: int) -> int:
    """How many jobs the pool runs at once (a cluster's threads, else --workers)."""
    return ex.threads if isinstance(ex, DaskExecutor) else max(1, workers)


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
    fut: Future[Detection]
    camera_height_mm: float | None
    radius_px: float  # expected dish radius at this camera height
    from_image: bool  # the UV frame's light was already checked from its image
    slot: int | None = None  # shared-memory slot holding its payloads

    def done(self) -> bool:
        return self.fut.done()

    def detection(self) -> Detection:
        try:
            return self.fut.result()
        except fetch.ImageFetchError as e:
            raise AnnotateError(str(e)) from None


def detect(job: tasks.PairJob) -> Detection:
    """tasks.process_pair where it runs (a worker), narrowed there to what the later
    stages read: the marker list and the silhouette, the slowest part of the output to
    unpickle, never travel back to the main process."""
    return Detection.from_output(tasks.process_pair(job))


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
        near = cam.fx / max(50.0, (h or DEFAULT_HEIGHT_MM) - DISH_SPAN_MM)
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

    def rim_radius_px(self, cam: CameraInfo, h: float | None) -> tuple[float, float] | None:
        """The rim's radius on the floor and at the highest it can stand: its top (the
        catalog's height over the rim) at most DISH_SPAN_MM over the floor. None with
        no camera height recorded: the range would be a guess's, and the silhouette
        keeps the fixed tolerance instead."""
        if not h:
            return None
        rim_max = max(0.0, DISH_SPAN_MM - self.dish.height_mm)
        return rim_radius_range(self.dish.diameter_mm, cam.fx, h, rim_max)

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
            track=white.track,
            rim_radius_px=self.rim_radius_px(cam, h),
        )


def submit(
    ex: Executor,
    payloads: Payloads,
    session: str,
    maker: JobMaker,
    cam: CameraInfo,
    h: float | None,
    pair: Pair,
    white: Frame,
    uv: Frame,
    from_image: bool,
) -> InFlight:
    job = maker.job(cam, h, uv, white)
    how, slot = payloads.pair(session, uv, white)
    if how is not None:
        job = replace(job, uv_b64=b"", white_b64=b"", fetch=how)
    fut = ex.submit(detect, job)
    return InFlight(pair, white, uv, fut, h, job.dish_radius_px, from_image, slot)
