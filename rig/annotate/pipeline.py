"""`rig annotate`: sessions in, dataset out. This module only wires the stages:

    source      frames in order, with the rig state around them
    frame_light each frame's light: its label, or its image (in the pool)
    pairing     UV frame + adjacent white frame
    dispatch    process_pair in the pool → Detection
    window      pairs finalised in order, once their neighbours are done
    (here)      light check of both images → motion → labels → dedup → export
    summary     summary.json

Streaming with bounded windows, results finalised in frame order, so a parallel
run gives the same dataset as an inline one. The session files are only read.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rig.annotate import tasks
from rig.annotate.accuracy import Accuracy
from rig.annotate.batching import Batching
from rig.annotate.dedup import Deduper, DedupInput
from rig.annotate.dispatch import (
    DaskExecutor,
    Detection,
    InFlight,
    JobMaker,
    Payloads,
    make_executor,
    make_payloads,
    slots,
    submit,
)
from rig.annotate.export import Exporter
from rig.annotate.export_coco import oks_sigmas
from rig.annotate.frame_light import IMAGE_FORMATS, FrameLights, LitFrame, frame_label
from rig.annotate.heap import return_freed_memory
from rig.annotate.keypoints import Keypoints
from rig.annotate.labels import Label, choose_box, in_image, tilt_angles
from rig.annotate.markers import ColourModel
from rig.annotate.motion import Carried, PairTimes, RigState, StateModel, compensate
from rig.annotate.options import Options
from rig.annotate.overlay_sources import ImageIndex
from rig.annotate.pairing import LightChecker, LightModel, Pair, Pairer, Unpaired
from rig.annotate.report import write_json
from rig.annotate.source import (
    AnnotateError,
    CameraInfo,
    Frame,
    FrameStream,
    SessionInfo,
    assumed_camera,
    dish_from_catalog,
    frame_count,
    session_info,
    session_names,
)
from rig.annotate.split import Balancer, Splitter, achieved
from rig.annotate.summary import RunResult, SessionStats, build_summary
from rig.annotate.window import PairWindow
from rig.session import SessionReader

Progress = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class Drop:
    reason: str
    detail: str = ""
    duplicate_of: str | None = None


class SessionRun:
    """One session through the stages into the shared exporter."""

    def __init__(
        self,
        opts: Options,
        info: SessionInfo,
        reader: SessionReader,
        ex: Executor,
        payloads: Payloads,
        out: Exporter,
        splitter: Splitter,
        balancer: Balancer,
        pose: bool,
        accuracy: Accuracy | None,
        images: ImageIndex | None = None,
    ) -> None:
        self.opts, self.info, self.reader, self.ex = opts, info, reader, ex
        self.images = images
        self.payloads = payloads
        self.out, self.accuracy = out, accuracy
        self.st = SessionStats(info.path, info.name, warnings=list(info.warnings))
        colour = ColourModel.from_catalog(info.dish.ink_rgb)
        light = LightModel()
        self.cam = info.camera
        self.maker = JobMaker.for_session(
            info.dish, colour, pose, opts.want_tight, opts.marker_radius_mm
        )
        if opts.calibrate:
            from rig.annotate.calibration import calibrate_session

            # calibration searches at the marker size detection uses (catalog mm, height)
            cam, maker = self.cam, self.maker
            sizes = (lambda h: maker.limits(cam, h)) if cam is not None else None
            cal = calibrate_session(
                reader, colour, opts.calibrate_frames, opts.light == "image", sizes
            )
            colour, light = cal.colour, cal.light
            self.maker = replace(self.maker, colour=colour)
            self.st.models["calibration"] = cal.info
        self.st.models["colour"] = colour.to_dict()
        self.st.models["light"] = light.to_dict()
        self.checker = LightChecker(light)
        self.dedup = Deduper(opts.dedup)
        self.stream = FrameStream(reader, images.add if images is not None else None)
        self.lights = FrameLights(ex, self.checker, payloads, info.path)
        self.window = PairWindow(light)
        self.period = 1.0 / (self.cam.fps if self.cam else 30.0)
        n = frame_count(info.path)
        self.splitter = splitter.for_duration(n * self.period if n else None)
        self.balancer = balancer
        self.pairer = Pairer(self.period)
        self.frames: dict[int, Frame] = {}  # lit, waiting for the pairer's decision
        self.t_first: float | None = None
        self.last_pushed = -1

    def camera(self) -> CameraInfo:
        if self.cam is None:
            raise AnnotateError(f"{self.info.path}: no camera metadata and no frame size")
        return self.cam

    # --- the loop ------------------------------------------------------------------------

    def run(self, progress: Progress | None) -> SessionStats:
        st, t_start = self.st, time.perf_counter()
        max_inflight = max(4, 6 * slots(self.ex, self.opts.workers))
        if isinstance(self.ex, Batching):
            # 5 batches a worker pair: at 3 (12 pairs) a worker waited for the main process
            # to gather its next batch (CPU/wall 1.12 against 1.37 unbatched, measured);
            # within the shared-memory ring's 8 slots a worker + 8
            n = slots(self.ex, self.opts.workers)
            max_inflight = max(max_inflight, self.ex.size * 5 * n // 2)
        for fr in self.stream:
            st.frames += 1
            if self.t_first is None:
                self.t_first = fr.t
            if not self._intake(fr):
                continue
            self._drain()
            while len(self.lights) + len(self.window) > max_inflight:
                self._block()
                self._drain()
            if progress is not None and st.frames % 25 == 0:
                progress(self._progress())
        while len(self.lights):
            self._block()
            self._lit()
        self._pairing(self.pairer.finish())
        while len(self.window):
            self._block()
            self._finalise_ready(final=True)
        st.truncated = self.reader.status.truncated
        st.problem = self.reader.status.problem
        if self.images is not None:
            self.images.metadata = self.reader.status.metadata
        if st.truncated:
            st.warnings.append(
                f"session is truncated ({st.problem}); annotated the {st.frames} frames before "
                "the damage"
            )
        st.seconds = time.perf_counter() - t_start
        if progress is not None:
            progress({**self._progress(), "done": True})
        return st

    def _progress(self) -> dict[str, Any]:
        st = self.st
        return {
            "session": self.info.name,
            "frames": st.frames,
            "pairs": st.pairs_seen,
            "kept": st.kept,
        }

    def _intake(self, fr: Frame) -> bool:
        """Frame → light stage; False when the frame cannot take part."""
        st = self.st
        if self.cam is None:
            m = fr.meta or {}
            if isinstance(m.get("width"), int) and isinstance(m.get("height"), int):
                self.cam = assumed_camera(int(m["width"]), int(m["height"]))
                st.warnings.append(
                    "no rig.camera metadata: frame size from /camera/frame, 90 degree "
                    "field of view assumed"
                )
        lab, why, from_image = frame_label(fr.meta, self.opts.light == "image")
        st.frames_by_label[lab if lab != "unknown" else "unlabelled"] += 1
        dropped = (fr.meta or {}).get("dropped_before")
        if isinstance(dropped, int) and dropped > 0:  # pairing never spans the gap (seq, time)
            st.camera_drop(fr.seq, dropped)
        if fr.image_b64 is None:
            return False
        if self.cam is None:
            _, size = tasks.frame_features(fr.image_b64, 1280)
            if size[0]:
                self.cam = assumed_camera(*size)
                st.warnings.append("no camera metadata: frame size from the first image")
        if fr.image_format not in IMAGE_FORMATS:
            st.unpaired[f"image format {fr.image_format!r}"] += 1
            return False
        self.lights.push(fr, lab, why, from_image, self.camera().width)
        return True

    def _drain(self) -> None:
        self._lit()
        self._finalise_ready()

    def _block(self) -> None:
        if isinstance(self.ex, Batching):  # what it gathered must be sent to be waited on
            self.ex.flush()
        futs = self.lights.pending() + self.window.pending()
        if futs:
            wait(futs, return_when=FIRST_COMPLETED)

    def _lit(self) -> None:
        for lit in self.lights.ready():
            self._count_image(lit)
            self.frames[lit.frame.seq] = lit.frame
            self.last_pushed = lit.frame.seq
            self._pairing(self.pairer.push(lit.ref))

    def _count_image(self, lit: LitFrame) -> None:
        if lit.verdict is not None:
            self.st.frames_by_image[lit.verdict.light] += 1

    def _pairing(self, outs: Any) -> None:
        st = self.st
        for o in outs:
            if isinstance(o, Pair):
                w = self.frames.pop(o.white.seq)
                u = self.frames.pop(o.uv.seq)
                cam = self.camera()
                h = self._height(w.t)
                st.pairs_seen += 1
                self.window.add(
                    submit(
                        self.ex,
                        self.payloads,
                        self.info.path,
                        self.maker,
                        cam,
                        h,
                        o,
                        w,
                        u,
                        o.uv.reason == "image",
                    )
                )
            else:
                assert isinstance(o, Unpaired)
                self.frames.pop(o.frame.seq, None)
                light = o.frame.light
                st.unpaired[f"{light}: {o.reason}" if light in ("white", "uv") else light] += 1
                if light == "uv":
                    self.out.drop(
                        self.info.name, None, o.frame.seq, "uv frame unpaired", None, o.reason
                    )

    def _pose_at(self, t: float) -> tuple[float, float, float] | None:
        v = self.stream.robot.at(t)
        return (v[0], v[1], v[2] if len(v) > 2 else float("nan")) if v else None

    def _state_at(self, t: float) -> RigState | None:
        """Robot pose, tilt and camera height as recorded, at time t (None without a pose
        or a height; no tilt recorded is a level platform)."""
        pose, h = self.stream.robot.at(t), self._height(t)
        if not pose or len(pose) < 3 or h is None or not all(map(math.isfinite, pose)):
            return None
        tilt = self.stream.tilt.at(t) or (0.0, 0.0)
        return RigState(pose[0], pose[1], pose[2], tilt[0], tilt[1], h)

    def _state_model(self) -> StateModel:
        cam = self.camera()
        return StateModel(
            self._state_at,
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            self.info.dish.height_mm,
            cam.exposure_s / 2 + cam.readout_s / 2,
        )

    def _height(self, t: float) -> float | None:
        v = self.stream.guide.at(t)
        return v[0] if v else None

    def _finalise_ready(self, final: bool = False) -> None:
        while (p := self.window.pop_ready(self.last_pushed, final)) is not None:
            drop = self._finalise(p)
            if drop is not None:
                self.st.dropped[drop.reason] += 1
                self.out.drop(
                    self.info.name,
                    p.white.seq,
                    p.uv.seq,
                    drop.reason,
                    drop.duplicate_of,
                    drop.detail,
                )
        self.window.prune(self.last_pushed)

    # --- one pair: light check → motion → label → dedup → export ----------------------------

    def _finalise(self, p: InFlight) -> Drop | None:
        d = p.detection()
        self.payloads.release(p.slot)
        if d.error:
            return Drop("undecodable image", d.error)
        drop = self._check_light(p, d)
        if drop is not None:
            return drop
        kp = d.keypoints
        assert kp is not None
        self.window.remember(p.uv.seq, p.uv.t, kp)
        if d.dish_centre is not None:
            self.window.remember_white(p.white.seq, p.white.t, d.dish_centre)
        if self.accuracy is not None:
            self.accuracy.uv_frame(p.uv.truth, kp, d.n_markers)
        if kp.grasp is None:
            return Drop("no marker", kp.note or "ink hidden or not in view")
        moved = self._carry(p, d, kp)
        if moved.interp == "uncompensated" and not self.opts.keep_uncompensated:
            return Drop(
                "uncompensated motion",
                "no UV frame, white-frame outline or odometry nearby to carry the markers "
                "to the white frame's time (--keep-uncompensated keeps it)",
            )
        return self._label(p, d, kp, moved)

    def _check_light(self, p: InFlight, d: Detection) -> Drop | None:
        """Both images checked for their light, unless already judged when lit."""
        assert d.uv_features is not None and d.white_features is not None
        st = self.st
        if not p.from_image:
            vu = self.checker.check(d.uv_features)
            st.frames_by_image[vu.light] += 1
            if vu.light != "uv":
                return Drop(f"uv frame {vu.light} by its image", vu.reason)
        if p.pair.white.reason != "image":  # else judged (and counted) when it was lit
            vw = self.checker.check_white(d.white_features)
            st.frames_by_image[vw.light] += 1
            if vw.light != "white":
                return Drop(f"white frame {vw.light} by its image", vw.reason)
        return None

    def _carry(self, p: InFlight, d: Detection, kp: Keypoints) -> Carried:
        w, u, h = p.white, p.uv, p.camera_height_mm
        moved = compensate(
            kp,
            PairTimes(w.seq, u.seq, w.t, u.t, self.period, p.radius_px),
            self.window.uv_keypoints,
            d.dish_centre,
            self.window.dish_centre,
            self._pose_at,
            self.camera().fx / max(50.0, h - self.info.dish.height_mm) if h else None,
            self._state_model(),
        )
        self.st.interp[moved.interp] += 1
        return moved

    def _label(self, p: InFlight, d: Detection, kp: Keypoints, moved: Carried) -> Drop | None:
        """Box, dedup against the last kept pair, split, export."""
        st, w, u, h, cam, dish = (
            self.st,
            p.white,
            p.uv,
            p.camera_height_mm,
            self.camera(),
            self.info.dish,
        )
        grasp = (moved.points[-1][0], moved.points[-1][1])
        pts = in_image(moved.points, cam.width, cam.height)
        size = (cam.width, cam.height)
        bx = choose_box(
            self.opts.want_tight,
            d.tight_box,
            d.tight_reason,
            grasp,
            dish.box_mm,
            cam.fx,
            h,
            size,
            pts,
        )
        if bx.box is None:
            return Drop("no box", "the box lies outside the image")
        st.boxes[bx.mode] += 1
        tilt = self.stream.tilt.at(w.t)
        dec = self.dedup.decide(
            DedupInput(
                name=f"{self.info.name}_{w.seq:06d}",
                points=[(x, y) if v > 0 else None for x, y, v in pts],
                camera_height_mm=h,
                tilt_vec=tilt,  # type: ignore[arg-type]
                thumb=d.thumb,
                thumb_scale=d.thumb_scale,
                dish_radius_px=p.radius_px,
                mm_per_px=(h / cam.fx) if h else None,
            )
        )
        if self.accuracy is not None:
            tight = bx.box if bx.mode == "tight" else None
            self.accuracy.pair(
                w.truth, grasp, pts, tight, bx.square, dec.keep, dec.reason, kp.grasp
            )
        if not dec.keep:
            return Drop("duplicate", dec.reason, dec.duplicate_of)
        tilt_deg, tilt_dir = tilt_angles(tilt)
        platform = None
        if h:
            platform = ((grasp[0] - cam.cx) * h / cam.fx, (grasp[1] - cam.cy) * h / cam.fy)
        t_rel = w.t - (self.t_first or 0.0)
        label = Label(
            session=self.info.name,
            white_seq=w.seq,
            uv_seq=u.seq,
            t=t_rel,
            class_id=dish.class_id,
            class_name=dish.name,
            width=cam.width,
            height=cam.height,
            grasp=grasp,
            grasp_conf=kp.grasp_confidence,
            keypoints=pts,
            kp_conf=list(kp.confidence),
            box=tuple(float(v) for v in bx.box),  # type: ignore[arg-type]
            box_mode=bx.mode,
            box_note=bx.note,
            camera_height_mm=h,
            tilt_deg=tilt_deg,
            tilt_dir_deg=tilt_dir,
            interp=moved.interp,
            keep_reason=dec.reason,
            split=self.balancer.assign(self.info.name, t_rel, platform, self.splitter),
        )
        self.out.keep(label, w.image_b64 or "", u.image_b64)
        st.kept += 1
        return None


class Annotator:
    """One run over one or more sessions into one dataset folder. With `index_images`,
    the pass over each session also gathers what its overlays draw from (`images`, by
    str(path) as given), so that writing them reads no session again."""

    def __init__(
        self, opts: Options, progress: Progress | None = None, index_images: bool = False
    ) -> None:
        self.opts = opts
        self.progress = progress
        self.sessions: list[SessionStats] = []
        self.index_images = index_images
        self.images: dict[str, ImageIndex] = {}

    def run(self, paths: Sequence[str | Path]) -> dict[str, Any]:
        opts = self.opts
        t0 = time.perf_counter()
        if not paths:
            raise AnnotateError("no session given")
        dish = (
            dish_from_catalog(opts.catalog, opts.dish)
            if opts.catalog is not None and opts.dish is not None
            else None
        )
        ps = [Path(p) for p in paths]
        infos = [session_info(p, n, dish) for p, n in zip(ps, session_names(ps), strict=True)]
        names: dict[int, str] = {}
        for info, _ in infos:
            names.update(info.names)
        pose = (
            opts.pose
            if opts.pose is not None
            else any(i.dish.keypoints == "nine" for i, _ in infos)
        )
        splitter = Splitter(opts.split, opts.seed, opts.split_by, opts.split_block_s)
        sigmas = {
            i.dish.class_id: oks_sigmas(i.dish.diameter_mm, opts.marker_radius_mm) for i, _ in infos
        }
        out = Exporter(
            opts.out,
            names,
            splitter.names(),
            pose,
            opts.coco,
            opts.contact_samples,
            opts.seed,
            sigmas,
        )
        accuracy: Accuracy | None = None
        balancer = Balancer(splitter)
        ex = make_executor(opts.executor, opts.workers, opts.scheduler)
        if isinstance(ex, ProcessPoolExecutor | DaskExecutor):
            return_freed_memory()  # this process only reads, pairs and writes (heap.py)
        if opts.executor == "dask":  # the cluster's size, for the summary
            opts = replace(opts, workers=slots(ex, opts.workers))
        payloads = None
        try:
            # the ring before the fork (the workers inherit it), both inside the try: a
            # fork that fails still shuts the pool and closes the exporter
            payloads = make_payloads(ex, opts.workers)
            _start_workers(ex, opts.workers)
            # a process pool's cost per task is the main process's: its pairs go in batches
            work = Batching(ex) if isinstance(ex, ProcessPoolExecutor) else ex
            for info, reader in infos:
                if info.sim and accuracy is None:
                    accuracy = Accuracy(opts.dedup.px)
                out.session(info.metadata)
                index = None
                if self.index_images and info.path not in self.images:  # once a file
                    index = self.images[info.path] = ImageIndex()
                run = SessionRun(
                    opts,
                    info,
                    reader,
                    work,
                    payloads,
                    out,
                    splitter,
                    balancer,
                    pose,
                    accuracy,
                    index,
                )
                self.sessions.append(run.st)
                run.run(self.progress)
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
            if payloads is not None:
                payloads.close()
            out.close()
        files = out.finish()
        warn = achieved(out.yolo.counts, opts.split)
        result = RunResult(
            pose=pose,
            splits=dict(out.yolo.counts),
            coverage=out.coverage_summary(),
            files=files,
            removed=out.removed,
            accuracy=accuracy.summary() if accuracy is not None else None,
            warnings=[warn] if warn else [],
        )
        summary = build_summary(opts, self.sessions, result, time.perf_counter() - t0)
        write_json(opts.out / "summary.json", summary)
        return summary


def _start_workers(ex: Executor, workers: int) -> None:
    """Start a process pool's workers now, before any session is read. A forked worker
    keeps a copy of every page the main process held when it forked, and the pages the
    main process then frees or reuses become the worker's own: forked at the first pair,
    each worker kept the frames read so far and the session's pages in the map (the
    release is the main process's) to its end, several MB each."""
    if not isinstance(ex, ProcessPoolExecutor):
        return
    before = set(multiprocessing.active_children())  # a library caller's own, if any
    try:
        ex.submit(os.getpid)  # with fork, the first submit forks every worker
    except BaseException as e:
        # the pool's thread that ends its workers at shutdown starts only once every
        # fork succeeded: those forked before the failure would outlive the pool and
        # hold this process's exit (multiprocessing joins its children then)
        # and a child started but not yet entered in the pool's table (a Ctrl-C there)
        for p in {*ex._processes.values(), *set(multiprocessing.active_children()) - before}:
            p.terminate()
            p.join()
        if isinstance(e, OSError):  # fork's EAGAIN (the process limit) or ENOMEM
            raise AnnotateError(
                f"could not start the {workers} worker processes: {e.strerror or e} "
                "(fewer --workers, or --workers 0 to work in this process)"
            ) from None
        raise


def annotate(
    paths: Sequence[str | Path],
    opts: Options,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Annotate sessions into opts.out; returns the summary (also written as summary.json)."""
    return Annotator(opts, progress).run(paths)


__all__ = ["AnnotateError", "Annotator", "Options", "annotate", "make_executor"]
