"""`rig annotate`: sessions in, dataset out.

Streaming, in order, with bounded windows:

    frames ──► light (label, or the image when the label is missing/untrusted)
           ──► Pairer (UV + adjacent white) ──► process_pair in the pool
           ──► finalise in order: light check of both images, motion compensation
               (the UV markers carried to the white frame's exposure time by the UV
               frames on both sides), box, dedup against the last kept pair, split,
               write image + label + manifest row (+ COCO), report and accuracy.

The session files are only read, never written.
"""

from __future__ import annotations

import base64
import math
import os
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Executor,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rig.annotate import tasks
from rig.annotate.accuracy import Accuracy
from rig.annotate.boxes import square_box, square_side_px
from rig.annotate.dedup import DedupConfig, Deduper, DedupInput
from rig.annotate.export_coco import CocoWriter
from rig.annotate.export_yolo import DatasetError, ManifestWriter, YoloWriter, prepare_root
from rig.annotate.keypoints import K_NINE, Keypoints, RingScale
from rig.annotate.labels import Label
from rig.annotate.markers import DEFAULT_MARKER_RADIUS_MM, ColourModel, MarkerLimits, calibrate
from rig.annotate.pairing import (
    FrameRef,
    LightChecker,
    LightModel,
    Pair,
    Pairer,
    Unpaired,
    calibrate_light,
    classify_rows,
    label_light,
)
from rig.annotate.report import Coverage, Reservoir, Sample, contact_sheet, write_json
from rig.annotate.source import (
    AnnotateError,
    CameraInfo,
    DishInfo,
    Frame,
    FrameStream,
    SessionInfo,
    camera_from_metadata,
    dish_from_metadata,
    open_session,
    parse_catalog_names,
    read_metadata,
)
from rig.annotate.split import Splitter
from rig.session import channels


@dataclass(frozen=True)
class Options:
    out: Path
    box: str = "auto"  # auto | tight | square
    pose: bool | None = None  # None: pose when the dish has nine keypoints
    split: tuple[float, ...] = (0.8, 0.1, 0.1)
    split_by: str = "time"  # time | cell
    split_block_s: float = 2.0
    seed: int = 0
    calibrate: bool = False
    dedup: DedupConfig = field(default_factory=DedupConfig)
    workers: int = 2
    executor: str = "process"  # process | thread | inline
    coco: bool = False
    light: str = "both"  # both: label and image must agree | image: ignore labels
    catalog: Path | None = None
    dish: str | None = None
    contact_samples: int = 12
    marker_radius_mm: float = DEFAULT_MARKER_RADIUS_MM
    calibrate_frames: int = 40


@dataclass
class SessionStats:
    path: str
    name: str
    frames: int = 0
    frames_by_label: Counter[str] = field(default_factory=Counter)
    frames_by_image: Counter[str] = field(default_factory=Counter)
    pairs_seen: int = 0
    kept: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    unpaired: Counter[str] = field(default_factory=Counter)
    truncated: bool = False
    problem: str = ""
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    interp: Counter[str] = field(default_factory=Counter)
    boxes: Counter[str] = field(default_factory=Counter)
    models: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "name": self.name,
            "frames": self.frames,
            "frames_by_label": dict(self.frames_by_label),
            "frames_by_image_check": dict(self.frames_by_image),
            "pairs_seen": self.pairs_seen,
            "pairs_kept": self.kept,
            "pairs_dropped": sum(self.dropped.values()),
            "dropped_by_reason": dict(self.dropped),
            "frames_unpaired_by_reason": dict(self.unpaired),
            "labels_motion_compensation": dict(self.interp),
            "boxes": dict(self.boxes),
            "truncated": self.truncated,
            "problem": self.problem,
            "warnings": self.warnings,
            "seconds": round(self.seconds, 3),
            "models": self.models,
        }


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


@dataclass
class _FrameSlot:
    frame: Frame
    ref: FrameRef
    fut: Future[Any] | None  # image classification, when the label is not used


@dataclass
class _PairSlot:
    pair: Pair
    white: Frame
    uv: Frame
    fut: Future[Any]
    camera_height_mm: float | None
    radius_px: float
    from_image: bool  # the UV frame's light was already checked from its image
    slot: int | None = None  # shared-memory slot holding its payloads


def _dish_override(opts: Options) -> DishInfo | None:
    if opts.catalog is None or opts.dish is None:
        return None
    from rig.config import ConfigError, load_catalog

    try:
        d = load_catalog(opts.catalog).get(opts.dish)
    except ConfigError as e:
        raise AnnotateError(str(e)) from None
    return DishInfo(
        name=d.name,
        class_id=d.class_id,
        diameter_mm=d.diameter_mm,
        height_mm=d.height_mm,
        box_mm=d.box_mm,
        ink_rgb=d.ink_rgb,
        keypoints=d.keypoints,
        shape=d.shape,
        top_diameter_mm=d.top_diameter_mm,
        pick_rim_diameter_mm=d.pick_rim_diameter_mm,
    )


def session_info(path: Path, name: str, opts: Options) -> tuple[SessionInfo, Any]:
    reader = open_session(path)
    meta = read_metadata(reader)
    warnings: list[str] = []
    dish = _dish_override(opts) or dish_from_metadata(meta, str(path))
    if dish is None:
        raise AnnotateError(
            f"{path}: no rig.dish metadata (not recorded by rig?); pass --catalog FILE --dish NAME"
        )
    cam = camera_from_metadata(meta)
    if cam is not None and cam.assumed:
        warnings.append("no camera intrinsics in the session: assuming a 90 degree field of view")
    names = parse_catalog_names(meta)
    names.setdefault(dish.class_id, dish.name)
    sim = meta.get(channels.META_SESSION, {}).get("sim", "false").lower() == "true"
    return SessionInfo(str(path), name, sim, dish, cam, names, meta, tuple(warnings)), reader


class Annotator:
    """One run over one or more sessions into one dataset folder."""

    def __init__(
        self, opts: Options, progress: Callable[[dict[str, Any]], None] | None = None
    ) -> None:
        self.opts = opts
        self.progress = progress
        self.accuracy: Accuracy | None = None
        self.sessions: list[SessionStats] = []
        self.coverage: Coverage | None = None
        self.reservoir = Reservoir(opts.contact_samples, opts.seed)
        self.splitter = Splitter(opts.split, opts.seed, opts.split_by, opts.split_block_s)
        self.names: dict[int, str] = {}
        self.pose = False
        self.frames_total = 0
        self.pairs_total = 0
        self.ring: PayloadRing | None = None

    # --- the run -------------------------------------------------------------------------

    def run(self, paths: Sequence[str | Path]) -> dict[str, Any]:
        opts = self.opts
        t0 = time.perf_counter()
        if not paths:
            raise AnnotateError("no session given")
        infos: list[tuple[SessionInfo, Any]] = []
        used: Counter[str] = Counter()
        for p in paths:
            path = Path(p)
            stem = (
                "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in path.stem) or "session"
            )
            used[stem] += 1
            name = stem if used[stem] == 1 else f"{stem}_{used[stem]}"
            infos.append(session_info(path, name, opts))
        for info, _ in infos:
            self.names.update(info.names)
        self.pose = (
            opts.pose
            if opts.pose is not None
            else any(i.dish.keypoints == "nine" for i, _ in infos)
        )
        try:
            removed = prepare_root(opts.out)
        except DatasetError as e:
            raise AnnotateError(str(e)) from None
        splits = self.splitter.names()
        self.yolo = YoloWriter(opts.out, self.names, splits, self.pose)
        self.manifest = ManifestWriter(opts.out)
        self.coco = CocoWriter(opts.out, self.names, splits) if opts.coco else None
        ex = make_executor(opts.executor, opts.workers)
        use_shm = (
            isinstance(ex, ProcessPoolExecutor) and os.environ.get("RIG_ANNOTATE_SHM", "1") == "1"
        )
        self.ring = PayloadRing(8 * max(1, opts.workers) + 8) if use_shm else None
        try:
            for info, reader in infos:
                self._session(info, reader, ex)
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
            if self.ring is not None:
                self.ring.close()
            self.manifest.close()
        self.yolo.finish()
        files = {"data.yaml": "data.yaml", "manifest": "manifest.csv", "dropped": "dropped.csv"}
        if self.coco is not None:
            files["coco"] = self.coco.finish()  # type: ignore[assignment]
        rep = opts.out / "report"
        if contact_sheet(self.reservoir.items, rep / "contact_sheet.png"):
            files["contact_sheet"] = "report/contact_sheet.png"
        if self.coverage is not None and self.coverage.heatmap(rep / "coverage.png"):
            files["coverage_heatmap"] = "report/coverage.png"
        elapsed = time.perf_counter() - t0
        summary = self._summary(elapsed, files, removed)
        write_json(opts.out / "summary.json", summary)
        return summary

    def _summary(self, elapsed: float, files: dict[str, Any], removed: list[str]) -> dict[str, Any]:
        from rig import __version__ as version

        dropped: Counter[str] = Counter()
        unpaired: Counter[str] = Counter()
        by_label: Counter[str] = Counter()
        by_image: Counter[str] = Counter()
        for s in self.sessions:
            dropped.update(s.dropped)
            unpaired.update(s.unpaired)
            by_label.update(s.frames_by_label)
            by_image.update(s.frames_by_image)
        seen = sum(s.pairs_seen for s in self.sessions)
        kept = sum(s.kept for s in self.sessions)
        out: dict[str, Any] = {
            "software": {"name": "rig", "version": version},
            "dataset": str(self.opts.out),
            "task": "pose" if self.pose else "detect",
            "frames": sum(s.frames for s in self.sessions),
            "frames_by_label": dict(by_label),
            "frames_by_image_check": dict(by_image),
            "pairs_seen": seen,
            "pairs_kept": kept,
            "pairs_dropped": seen - kept,
            "dropped_by_reason": dict(dropped),
            "frames_unpaired_by_reason": dict(unpaired),
            "splits": dict(self.yolo.counts),
            "coverage_fraction": round(self.coverage.fraction(), 4) if self.coverage else 0.0,
            "timing": {
                "seconds": round(elapsed, 3),
                "pairs_per_s": round(seen / elapsed, 1) if elapsed > 0 else None,
                "frames_per_s": round(self.frames_total / elapsed, 1) if elapsed > 0 else None,
                "workers": self.opts.workers,
                "executor": self.opts.executor,
            },
            "options": {
                "box": self.opts.box,
                "split": list(self.opts.split),
                "split_by": self.opts.split_by,
                "seed": self.opts.seed,
                "dedup_px": self.opts.dedup.px,
                "dedup_mm": self.opts.dedup.mm,
                "calibrate": self.opts.calibrate,
                "light": self.opts.light,
            },
            "sessions": [s.to_dict() for s in self.sessions],
            "files": files,
            "removed_from_previous_export": removed,
        }
        if self.accuracy is not None:
            out["accuracy"] = self.accuracy.summary()
        return out

    # --- one session ---------------------------------------------------------------------

    def _calibrate(
        self, info: SessionInfo, reader: Any, colour: ColourModel, cam: CameraInfo | None
    ) -> tuple[ColourModel, LightModel, dict[str, Any]]:
        """Colour and light models from the first UV/white frames of the session."""
        uv_imgs: list[np.ndarray] = []
        white_f: list[np.ndarray] = []
        uv_f: list[np.ndarray] = []
        n = 0
        for fr in FrameStream(reader):
            n += 1
            if n > 20 * self.opts.calibrate_frames or len(uv_imgs) >= self.opts.calibrate_frames:
                break
            lab, _ = label_light(fr.meta)
            if fr.image_b64 is None or lab not in ("white", "uv"):
                continue
            img = tasks.decode(fr.image_b64)
            if img is None:
                continue
            feats = tasks.row_features(img)
            if classify_rows(feats, LightModel()).light != lab:
                continue
            if lab == "uv":
                uv_imgs.append(img)
                uv_f.append(feats)
            else:
                white_f.append(feats)
        cal = calibrate(uv_imgs, colour)
        light = calibrate_light(white_f, uv_f, LightModel())
        return (
            cal.model,
            light,
            {
                "frames": cal.frames,
                "ink_pixels": cal.ink_pixels,
                "blobs": cal.blobs,
                "blobs_rejected": cal.blobs_rejected,
                "note": cal.note,
            },
        )

    def _session(self, info: SessionInfo, reader: Any, ex: Executor) -> None:
        opts = self.opts
        st = SessionStats(info.path, info.name, warnings=list(info.warnings))
        self.sessions.append(st)
        t_start = time.perf_counter()
        dish = info.dish
        colour = ColourModel.from_catalog(dish.ink_rgb)
        light_model = LightModel()
        if opts.calibrate:
            colour, light_model, calinfo = self._calibrate(info, reader, colour, info.camera)
            st.models["calibration"] = calinfo
        st.models["colour"] = colour.to_dict()
        st.models["light"] = light_model.to_dict()
        checker = LightChecker(light_model)
        layout = dish.keypoints if dish.keypoints in ("grasp", "nine") else "grasp"
        k = K_NINE if (self.pose or layout == "nine") else 1
        cam = info.camera
        if info.sim and self.accuracy is None:
            self.accuracy = Accuracy(opts.dedup.px)
        dedup = Deduper(opts.dedup)
        want_tight = opts.box in ("auto", "tight")
        stream = FrameStream(reader)
        frames_q: deque[_FrameSlot] = deque()
        pairs_q: deque[_PairSlot] = deque()
        uv_done: dict[int, tuple[float, Keypoints]] = {}
        t_first: float | None = None
        last_pushed = -1
        period = 1.0 / (cam.fps if cam else 30.0)
        max_inflight = max(4, 6 * max(1, opts.workers))
        pairer = Pairer(period)

        def camera() -> CameraInfo:
            nonlocal cam
            if cam is None:
                raise AnnotateError(f"{info.path}: no camera metadata and no frame size")
            return cam

        def height_at(t: float) -> float | None:
            v = stream.guide.at(t)
            return v[0] if v else None

        def limits_for(h: float | None) -> MarkerLimits:
            c = camera()
            # the markers sit between the platform and the dish top: allow both ends
            near = c.fx / max(50.0, (h or 500.0) - 150.0)
            far = c.fx / max(50.0, (h or 500.0))
            lo = MarkerLimits.for_scale(far, opts.marker_radius_mm)
            hi = MarkerLimits.for_scale(near, opts.marker_radius_mm)
            return MarkerLimits(
                lo.min_area * 0.5, hi.max_area, (lo.expected_area + hi.expected_area) / 2
            )

        pick_mm = (
            dish.pick_rim_diameter_mm or (dish.top_diameter_mm or dish.diameter_mm * 0.45) * 0.7
        )

        def ring_scale(h: float | None) -> RingScale | None:
            if layout != "nine" or not h:
                return None
            return RingScale.from_dish(pick_mm / 2, dish.diameter_mm / 2, camera().fx, h)

        def submit_pair(p: Pair, w: Frame, u: Frame, from_image: bool) -> None:
            c = camera()
            h = height_at(w.t)
            radius = dish.diameter_mm / 2 * c.fx / (h if h else 500.0)
            job = tasks.PairJob(
                uv_b64=u.image_b64 or "",
                white_b64=w.image_b64 or "",
                width=c.width,
                height=c.height,
                colour=colour,
                limits=limits_for(h),
                layout=layout,
                k=k,
                tight=want_tight,
                dish_radius_px=radius,
                ring_scale=ring_scale(h),
            )
            slot = None
            if (
                self.ring is not None
                and isinstance(job.uv_b64, bytes)
                and isinstance(job.white_b64, bytes)
            ):
                placed = self.ring.put(job.uv_b64, job.white_b64)
                if placed is not None:
                    job = replace(job, uv_b64=b"", white_b64=b"", shm=placed[0])
                    slot = placed[1]
            st.pairs_seen += 1
            pairs_q.append(
                _PairSlot(p, w, u, ex.submit(tasks.process_pair, job), h, radius, from_image, slot)
            )

        frames_by_seq: dict[int, Frame] = {}

        def on_pairing(outs: Any) -> None:
            for o in outs:
                if isinstance(o, Pair):
                    w = frames_by_seq.pop(o.white.seq)
                    u = frames_by_seq.pop(o.uv.seq)
                    submit_pair(o, w, u, o.uv.reason == "image")
                else:
                    assert isinstance(o, Unpaired)
                    frames_by_seq.pop(o.frame.seq, None)
                    st.unpaired[
                        f"{o.frame.light}: {o.reason}"
                        if o.frame.light in ("white", "uv")
                        else o.frame.light
                    ] += 1
                    if o.frame.light == "uv":
                        self.manifest.dropped(
                            info.name, None, o.frame.seq, "uv frame unpaired", None, o.reason
                        )

        def drain_frames() -> None:
            nonlocal last_pushed
            while frames_q and (frames_q[0].fut is None or frames_q[0].fut.done()):
                s = frames_q.popleft()
                if s.fut is not None:
                    feats, _ = s.fut.result()
                    if feats is None:
                        s.ref.light, s.ref.reason = "undecodable", "image could not be decoded"
                    else:
                        v = checker.check_any(feats)
                        st.frames_by_image[v.light] += 1
                        s.ref.light, s.ref.reason = (
                            v.light,
                            "image" if v.light in ("white", "uv") else v.reason,
                        )
                frames_by_seq[s.frame.seq] = s.frame
                last_pushed = s.frame.seq
                on_pairing(pairer.push(s.ref))

        def ready_to_finalise(ps: _PairSlot, final: bool) -> bool:
            if not ps.fut.done():
                return False
            if final:
                return all(q.fut.done() for q in pairs_q)
            w = ps.pair.white.seq
            # helpers: UV frames up to 3 before and 5 after the white frame (pairs ahead)
            if last_pushed <= w + 5:
                return False
            return all(q.fut.done() for q in pairs_q if w - 3 <= q.pair.uv.seq <= w + 5)

        def uv_lookup(seq: int) -> tuple[float, Keypoints] | None:
            if seq in uv_done:
                return uv_done[seq]
            for q in pairs_q:  # a pair ahead, done but not finalised yet
                if q.pair.uv.seq == seq and q.fut.done():
                    r = q.fut.result()
                    if r.error or r.keypoints is None or r.uv_features is None:
                        return None
                    if classify_rows(r.uv_features, checker.model).light != "uv":
                        return None
                    return (q.uv.t, r.keypoints)
            return None

        def drain_pairs(final: bool = False) -> None:
            while pairs_q and ready_to_finalise(pairs_q[0], final):
                self._finalise(
                    pairs_q.popleft(),
                    info,
                    camera(),
                    st,
                    checker,
                    uv_done,
                    uv_lookup,
                    stream,
                    dedup,
                    t_first or 0.0,
                    period,
                )
            for s in [s for s in uv_done if s < last_pushed - 64]:
                del uv_done[s]

        def block_once() -> None:
            futs = [s.fut for s in frames_q if s.fut is not None and not s.fut.done()]
            futs += [p.fut for p in pairs_q if not p.fut.done()]
            if futs:
                wait(futs, return_when=FIRST_COMPLETED)

        for fr in stream:
            st.frames += 1
            self.frames_total += 1
            if t_first is None:
                t_first = fr.t
            if cam is None:
                m = fr.meta or {}
                if isinstance(m.get("width"), int) and isinstance(m.get("height"), int):
                    w, h = int(m["width"]), int(m["height"])
                    cam = CameraInfo(
                        w, h, 30.0, w / 2, w / 2, (w - 1) / 2, (h - 1) / 2, assumed=True
                    )
                    st.warnings.append(
                        "no rig.camera metadata: frame size from /camera/frame, 90 degree "
                        "field of view assumed"
                    )
            lab, why = label_light(fr.meta)
            st.frames_by_label[lab if lab != "unknown" else "unlabelled"] += 1
            if fr.image_b64 is None:
                continue
            if cam is None:
                _, size = tasks.frame_features(fr.image_b64, 1280)
                if size[0]:
                    w, h = size
                    cam = CameraInfo(
                        w, h, 30.0, w / 2, w / 2, (w - 1) / 2, (h - 1) / 2, assumed=True
                    )
                    st.warnings.append("no camera metadata: frame size from the first image")
            if fr.image_format not in ("jpeg", "jpg", "png", "webp"):
                st.unpaired[f"image format {fr.image_format!r}"] += 1
                continue
            use_image = opts.light == "image" or lab == "unknown"
            if use_image:
                ref = FrameRef(fr.seq, fr.t, "unknown", why)
                fut: Future[Any] | None = ex.submit(
                    tasks.frame_features, fr.image_b64, camera().width
                )
            else:
                ref = FrameRef(fr.seq, fr.t, lab, "label" if lab in ("white", "uv") else why or lab)
                fut = None
                if lab not in ("white", "uv"):
                    ref.reason = f"labelled {lab}"
            frames_q.append(_FrameSlot(fr, ref, fut))
            drain_frames()
            drain_pairs()
            while len(frames_q) + len(pairs_q) > max_inflight:
                block_once()
                drain_frames()
                drain_pairs()
            if self.progress is not None and st.frames % 25 == 0:
                self.progress(
                    {
                        "session": info.name,
                        "frames": st.frames,
                        "pairs": st.pairs_seen,
                        "kept": st.kept,
                    }
                )
        while frames_q:
            block_once()
            drain_frames()
        on_pairing(pairer.finish())
        while pairs_q:
            block_once()
            drain_pairs(final=True)
        st.truncated = reader.status.truncated
        st.problem = reader.status.problem
        if st.truncated:
            st.warnings.append(
                f"session is truncated ({st.problem}); annotated the {st.frames} frames before "
                "the damage"
            )
        st.seconds = time.perf_counter() - t_start
        if self.progress is not None:
            self.progress(
                {
                    "session": info.name,
                    "frames": st.frames,
                    "pairs": st.pairs_seen,
                    "kept": st.kept,
                    "done": True,
                }
            )

    # --- one pair ------------------------------------------------------------------------

    def _finalise(
        self,
        ps: _PairSlot,
        info: SessionInfo,
        cam: CameraInfo,
        st: SessionStats,
        checker: LightChecker,
        uv_done: dict[int, tuple[float, Keypoints]],
        uv_lookup: Callable[[int], tuple[float, Keypoints] | None],
        stream: FrameStream,
        dedup: Deduper,
        t_first: float,
        period: float,
    ) -> None:
        opts = self.opts
        r: tasks.PairOutput = ps.fut.result()
        if self.ring is not None:
            self.ring.release(ps.slot)
        w, u = ps.white, ps.uv
        ws, us = w.seq, u.seq
        acc = self.accuracy

        def drop(reason: str, detail: str = "", dup: str | None = None) -> None:
            st.dropped[reason] += 1
            self.manifest.dropped(info.name, ws, us, reason, dup, detail)

        if r.error:
            return drop("undecodable image", r.error)
        assert (
            r.uv_features is not None and r.white_features is not None and r.keypoints is not None
        )
        if not ps.from_image:
            vu = checker.check(r.uv_features)
            st.frames_by_image[vu.light] += 1
            if vu.light != "uv":
                return drop(f"uv frame {vu.light} by its image", vu.reason)
        vw = checker.check_white(r.white_features)
        st.frames_by_image[vw.light] += 1
        if vw.light != "white":
            return drop(f"white frame {vw.light} by its image", vw.reason)
        kp = r.keypoints
        uv_done[us] = (u.t, kp)
        if acc is not None:
            acc.uv_frame(u.truth, kp, len(r.markers))
        if kp.grasp is None:
            return drop("no marker", kp.note or "ink hidden or not in view")
        width, height = cam.width, cam.height
        # carry the markers to the white frame's time: interpolate with the UV frame on
        # its other side, or extrapolate with the next UV frame on the same side
        sign = 1 if ws > us else -1
        helper = None
        for s in (ws + sign, ws + 2 * sign, ws + 3 * sign):
            hh = uv_lookup(s)
            if hh is not None and abs(hh[0] - w.t) <= 2.5 * period:
                helper = hh
                break
        if helper is None:
            d = 1 if us > ws else -1
            for s in (us + d, us + 2 * d, us + 3 * d):
                hh = uv_lookup(s)
                if hh is not None and abs(hh[0] - u.t) <= 2.5 * period:
                    helper = hh
                    break
        pts = list(kp.points)
        conf = list(kp.confidence)
        interp = "none"
        if helper is not None and helper[0] != u.t:
            a = (w.t - u.t) / (helper[0] - u.t)
            hp = helper[1].points
            # a keypoint that jumped further than a dish can move is a different marker
            max_step = max(3.0, 0.35 * ps.radius_px) * max(1.0, abs(helper[0] - u.t) / period)
            moved_any = False
            for i, ((x, y, v), (hx, hy, hv)) in enumerate(zip(pts, hp, strict=False)):
                if v > 0 and hv > 0 and math.hypot(hx - x, hy - y) <= max_step:
                    pts[i] = (x + a * (hx - x), y + a * (hy - y), v)
                    moved_any = True
            if moved_any:
                interp = "interpolated" if 0 <= a <= 1 else "extrapolated"
        st.interp[interp] += 1
        grasp = (pts[-1][0], pts[-1][1]) if pts[-1][2] > 0 else None
        if grasp is None:
            return drop("no marker", "grasp marker not seen")
        pts = [
            (x, y, v) if (0 <= x <= width - 1 and 0 <= y <= height - 1) else (0.0, 0.0, 0)
            for x, y, v in pts
        ]
        raw_grasp = kp.grasp
        h = ps.camera_height_mm
        side = square_side_px(info.dish.box_mm, cam.fx, h if h else 500.0)
        square = square_box(grasp, side, width, height)
        box, mode, note = None, "square", ""
        if opts.box in ("auto", "tight") and r.tight is not None and r.tight.box is not None:
            box, mode = r.tight.box, "tight"
        elif opts.box in ("auto", "tight"):
            note = f"tight box failed: {r.tight.reason if r.tight else 'no seed'}; square box"
        if box is None:
            box = square
        if box is None:
            return drop("no box", "the box lies outside the image")
        st.boxes[mode] += 1
        tilt = stream.tilt.at(w.t)
        tilt_deg = math.hypot(*tilt) if tilt else None
        tilt_dir = (
            (math.degrees(math.atan2(tilt[1], tilt[0])) % 360)
            if tilt and tilt_deg
            else (0.0 if tilt else None)
        )
        name = f"{info.name}_{ws:06d}"
        mm_per_px = (h / cam.fx) if h else None
        dec = dedup.decide(
            DedupInput(
                name=name,
                points=[(x, y) if v > 0 else None for x, y, v in pts],
                camera_height_mm=h,
                tilt_vec=tilt,  # type: ignore[arg-type]
                thumb=r.thumb,
                thumb_scale=r.thumb_scale,
                dish_radius_px=ps.radius_px,
                mm_per_px=mm_per_px,
            )
        )
        if acc is not None:
            acc.pair(
                w.truth,
                grasp,
                pts,
                box if mode == "tight" else None,
                square,
                dec.keep,
                dec.reason,
                raw_grasp,
            )
        if not dec.keep:
            return drop("duplicate", dec.reason, dec.duplicate_of)
        platform = None
        if h:
            platform = ((grasp[0] - cam.cx) * h / cam.fx, (grasp[1] - cam.cy) * h / cam.fy)
        label = Label(
            session=info.name,
            white_seq=ws,
            uv_seq=us,
            t=w.t - t_first,
            class_id=info.dish.class_id,
            class_name=info.dish.name,
            width=width,
            height=height,
            grasp=grasp,
            grasp_conf=kp.grasp_confidence,
            keypoints=pts,
            kp_conf=conf,
            box=tuple(float(v) for v in box),  # type: ignore[arg-type]
            box_mode=mode,
            box_note=note,
            camera_height_mm=h,
            tilt_deg=tilt_deg,
            tilt_dir_deg=tilt_dir,
            interp=interp,
            keep_reason=dec.reason,
        )
        label.split = self.splitter.assign(info.name, label.t, platform)
        jpeg = base64.b64decode(w.image_b64 or "")
        self.yolo.write(label, jpeg)
        self.manifest.row(label)
        if self.coco is not None:
            self.coco.add(label)
        st.kept += 1
        if self.coverage is None:
            self.coverage = Coverage(width, height)
        self.coverage.add(*grasp)
        wb, ub = w.image_b64 or "", u.image_b64
        self.reservoir.offer(lambda: Sample(replace(label), wb, ub))


def annotate(
    paths: Sequence[str | Path],
    opts: Options,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Annotate sessions into opts.out; returns the summary (also written as summary.json)."""
    return Annotator(opts, progress).run(paths)


__all__ = ["AnnotateError", "Annotator", "Options", "annotate", "make_executor"]
