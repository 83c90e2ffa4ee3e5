"""Read a session for annotation: metadata, and frames streamed in order with
their label, image, truth, and the rig state around them.

Everything goes through rig.session.SessionReader (the contract), which reads
linearly and survives truncation. Memory is bounded: frames are yielded as soon
as they are complete, device states are kept for a sliding window.
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.session import SessionError, SessionReader, channels
from rig.session.scan import MessagePos

TOPICS = (
    channels.IMAGE,
    channels.FRAME,
    channels.TRUTH,
    channels.GUIDE,
    channels.TILT,
    channels.ROBOT,
    channels.TRACK,
)


_TAPPED = frozenset((channels.IMAGE, channels.FRAME, channels.TRUTH))


class AnnotateError(RuntimeError):
    """Input that cannot be annotated; the message says what and what to do."""


def _f(d: dict[str, str], key: str, default: float | None = None) -> float | None:
    try:
        return float(d[key])
    except (KeyError, ValueError):
        return default


@dataclass(frozen=True)
class DishInfo:
    name: str
    class_id: int
    diameter_mm: float
    height_mm: float
    box_mm: float
    ink_rgb: tuple[int, int, int]
    keypoints: str  # grasp | nine
    shape: str = "bowl"
    top_diameter_mm: float = 0.0
    pick_rim_diameter_mm: float = 0.0


@dataclass(frozen=True)
class CameraInfo:
    width: int
    height: int
    fps: float
    fx: float
    fy: float
    cx: float
    cy: float
    exposure_s: float = 0.0
    readout_s: float = 0.0
    height_at_zero_mm: float | None = None
    assumed: bool = (
        False  # intrinsics guessed (90 degree field of view): square boxes are approximate
    )


@dataclass(frozen=True)
class SessionInfo:
    path: str
    name: str  # unique short name used in file names
    sim: bool
    dish: DishInfo
    camera: CameraInfo | None  # None until the first frame if metadata lacks it
    names: dict[int, str]
    metadata: dict[str, dict[str, str]] = field(default_factory=dict, repr=False)
    warnings: tuple[str, ...] = ()


def dish_from_metadata(meta: dict[str, dict[str, str]], path: str) -> DishInfo | None:
    d = meta.get(channels.META_DISH)
    if not d:
        return None
    try:
        ink = tuple(int(float(x)) for x in d["ink_rgb"].split(","))
        if len(ink) != 3:
            raise ValueError(d["ink_rgb"])
        diameter = float(d["diameter_mm"])
        top = _f(d, "top_diameter_mm", 0.0) or 0.0
        return DishInfo(
            name=d["name"],
            class_id=int(float(d["class_id"])),
            diameter_mm=diameter,
            height_mm=_f(d, "height_mm", 0.0) or 0.0,
            box_mm=_f(d, "box_mm", diameter * 1.05) or diameter * 1.05,
            ink_rgb=(ink[0], ink[1], ink[2]),
            keypoints=d.get("keypoints", "grasp"),
            shape=d.get("shape", "bowl"),
            top_diameter_mm=top,
            pick_rim_diameter_mm=_f(d, "pick_rim_diameter_mm", 0.0) or 0.0,
        )
    except (KeyError, ValueError) as e:
        raise AnnotateError(
            f"{path}: metadata rig.dish is incomplete or malformed ({e}); pass --catalog and --dish"
        ) from None


def camera_from_metadata(meta: dict[str, dict[str, str]]) -> CameraInfo | None:
    c = meta.get(channels.META_CAMERA)
    if not c or "width" not in c or "height" not in c:
        return None
    w, h = int(float(c["width"])), int(float(c["height"]))
    fx = _f(c, "fx")
    assumed = fx is None
    fx = fx or (w / 2)  # 90 degree horizontal field of view
    return CameraInfo(
        width=w,
        height=h,
        fps=_f(c, "fps", 30.0) or 30.0,
        fx=fx,
        fy=_f(c, "fy", fx) or fx,
        cx=_f(c, "cx", (w - 1) / 2) or (w - 1) / 2,
        cy=_f(c, "cy", (h - 1) / 2) or (h - 1) / 2,
        exposure_s=_f(c, "exposure_s", 0.0) or 0.0,
        readout_s=_f(c, "readout_s", 0.0) or 0.0,
        height_at_zero_mm=_f(c, "height_at_zero_mm"),
        assumed=assumed,
    )


def read_metadata(reader: SessionReader) -> dict[str, dict[str, str]]:
    return reader.metadata(until=(channels.META_DISH, channels.META_CAMERA))


def frame_count(path: str | Path) -> int | None:
    """Images in a finished session, from the MCAP summary (None when truncated)."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                return None
            ids = [cid for cid, ch in summary.channels.items() if ch.topic == channels.IMAGE]
            return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)
    except Exception:
        return None


class Track:
    """Timestamped scalar samples: interpolated at any time, pruned behind a window.

    Held in plain lists from `_lo` on (pruning moves `_lo`, and compacts the lists now
    and then), so that `at` bisects in place instead of copying the window per call."""

    def __init__(self, keep_s: float = 30.0) -> None:
        self._t: list[float] = []
        self._v: list[tuple[float, ...]] = []
        self._lo = 0
        self.keep_s = keep_s

    def add(self, t: float, *v: float) -> None:
        ts = self._t
        if len(ts) > self._lo and t < ts[-1]:
            return  # out of order: ignore
        ts.append(t)
        self._v.append(v)
        lo, cut = self._lo, t - self.keep_s
        while lo < len(ts) and ts[lo] < cut:
            lo += 1
        if lo > 1024 and lo > len(ts) // 2:
            del ts[:lo], self._v[:lo]
            lo = 0
        self._lo = lo

    def __bool__(self) -> bool:
        return len(self._t) > self._lo

    def at(self, t: float) -> tuple[float, ...] | None:
        ts, vs, lo = self._t, self._v, self._lo
        n = len(ts)
        if n <= lo:
            return None
        i = bisect.bisect_left(ts, t, lo)
        if i == lo:
            return vs[lo]
        if i >= n:
            return vs[-1]
        t0, t1 = ts[i - 1], ts[i]
        a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        return tuple(x0 + a * (x1 - x0) for x0, x1 in zip(vs[i - 1], vs[i], strict=True))


@dataclass
class Frame:
    seq: int
    t: float  # exposure start, s
    meta: dict[str, Any] | None
    image_b64: bytes | str | None  # base64 JPEG as stored (decoded in the workers)
    image_format: str
    truth: dict[str, Any] | None
    image_pos: MessagePos | None = None  # the image message in the file, for remote workers
    # the sweep's /track/dish fix of this frame (centre x, y, radius in full-resolution
    # pixels), when it found the dish: the box stage's fallback silhouette
    track: tuple[float, float, float] | None = None

    @property
    def label(self) -> str | None:
        return self.meta.get("light") if self.meta else None


class FrameStream:
    """Iterates frames in sequence order, with guide/tilt/robot tracks filled up to the
    frames read so far (read a couple of frames ahead before asking about frame t)."""

    def __init__(
        self, reader: SessionReader, tap: Callable[[str, dict[str, Any]], None] | None = None
    ) -> None:
        self.reader = reader
        # sees every image, frame and truth record as read (the overlays' ImageIndex)
        self.tap = tap
        self.guide = Track()
        self.tilt = Track()
        self.robot = Track()  # x_mm, y_mm, heading_deg unwrapped (continuous), or nan
        self._heading: float | None = None
        self.duplicates = 0
        self.images_without_meta = 0
        self.meta_without_image = 0

    def _unwrap(self, deg: float) -> float:
        """The heading made continuous across +-180 so that it interpolates."""
        if self._heading is not None:
            deg = self._heading + (deg - self._heading + 180.0) % 360.0 - 180.0
        self._heading = deg
        return deg

    def __iter__(self) -> Iterator[Frame]:
        pending: dict[int, dict[str, Any]] = {}
        last_emitted = -1

        def flush(upto: int) -> Iterator[Frame]:
            nonlocal last_emitted
            for s in sorted(k for k in pending if k < upto):
                p = pending.pop(s)
                if p.get("image") is None:
                    self.meta_without_image += 1
                    continue
                if s <= last_emitted:
                    self.duplicates += 1
                    continue
                meta = p.get("meta")
                if meta is None:
                    self.images_without_meta += 1
                img = p["image"]
                t = (
                    float(meta["t"])
                    if meta and isinstance(meta.get("t"), int | float)
                    else p["log_t"]
                )
                last_emitted = s
                yield Frame(
                    s,
                    t,
                    meta,
                    img.get("data"),
                    str(img.get("format", "jpeg")),
                    p.get("truth"),
                    p.get("image_pos"),
                    p.get("track"),
                )

        tap = self.tap
        try:
            for rec in self.reader.records(TOPICS, raw_image_data=True):
                d = rec.data
                topic = rec.topic
                if tap is not None and topic in _TAPPED:
                    tap(topic, d)
                if topic == channels.GUIDE:
                    h = d.get("camera_height_mm")
                    if isinstance(h, int | float):
                        self.guide.add(float(d.get("t", rec.t)), float(h))
                    continue
                if topic == channels.TILT:
                    tau = d.get("measured_tilt_deg")
                    phi = d.get("measured_direction_deg")
                    if not isinstance(tau, int | float):
                        tau, phi = d.get("commanded_tilt_deg"), d.get("commanded_direction_deg")
                    if isinstance(tau, int | float) and isinstance(phi, int | float):
                        a = math.radians(float(phi))
                        self.tilt.add(
                            float(d.get("t", rec.t)),
                            float(tau) * math.cos(a),
                            float(tau) * math.sin(a),
                        )
                    continue
                if topic == channels.ROBOT:
                    x, y = d.get("x_mm"), d.get("y_mm")
                    if isinstance(x, int | float) and isinstance(y, int | float):
                        hd = d.get("heading_deg")
                        head = self._unwrap(float(hd)) if isinstance(hd, int | float) else math.nan
                        self.robot.add(float(d.get("t", rec.t)), float(x), float(y), head)
                    continue
                seq = d.get("seq")
                if not isinstance(seq, int):
                    continue
                if topic == channels.TRACK:
                    # written a frame or more late: kept when its frame is still pending,
                    # and it says nothing about which frames are complete
                    if seq in pending:
                        pending[seq]["track"] = _track_fix(d)
                    continue
                slot = pending.setdefault(seq, {"log_t": rec.t})
                if topic == channels.IMAGE:
                    slot["image"] = d
                    slot["image_pos"] = rec.pos
                elif topic == channels.FRAME:
                    slot["meta"] = d
                elif topic == channels.TRUTH:
                    slot["truth"] = d
                # everything two frames back is as complete as it will get
                yield from flush(seq - 1)
        finally:
            pass
        yield from flush(1 << 62)


def _track_fix(d: dict[str, Any]) -> tuple[float, float, float] | None:
    """A /track/dish record's centre and radius, or None when it did not find the dish
    or the sweep's pose filter rejected the fix (`used` false: too far from the pose
    for the dish, the tracker most likely on clutter or a neighbour; a prior there
    would draw the box stage's outline to it). Records without `used` count as used."""
    c, r = d.get("centre_px"), d.get("radius_px")
    if not d.get("found") or d.get("used") is False or not isinstance(c, list) or len(c) != 2:
        return None
    x, y = c
    if not (isinstance(x, int | float) and isinstance(y, int | float)):
        return None
    if not isinstance(r, int | float):
        return None
    return float(x), float(y), float(r)


def parse_catalog_names(meta: dict[str, dict[str, str]]) -> dict[int, str]:
    raw = meta.get(channels.META_CATALOG, {}).get("names")
    if not raw:
        return {}
    try:
        return {int(k): str(v) for k, v in json.loads(raw).items()}
    except (ValueError, AttributeError):
        return {}


def open_session(path: str | Path) -> SessionReader:
    try:
        return SessionReader(path)
    except SessionError as e:
        raise AnnotateError(str(e)) from None


def dish_from_catalog(catalog: Path, name: str) -> DishInfo:
    """The dish NAME of a catalog file (for sessions without rig.dish metadata)."""
    from rig.config import ConfigError, load_catalog

    try:
        d = load_catalog(catalog).get(name)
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


def session_info(
    path: Path, name: str, dish: DishInfo | None = None
) -> tuple[SessionInfo, SessionReader]:
    """Open a session and read what annotating it needs up front; `dish` overrides
    the session's own rig.dish."""
    reader = open_session(path)
    meta = read_metadata(reader)
    warnings: list[str] = []
    dish = dish or dish_from_metadata(meta, str(path))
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


def assumed_camera(width: int, height: int) -> CameraInfo:
    """A camera of this frame size with a 90 degree field of view."""
    return CameraInfo(
        width, height, 30.0, width / 2, width / 2, (width - 1) / 2, (height - 1) / 2, assumed=True
    )


def session_names(paths: list[Path]) -> list[str]:
    """Unique short names for file names, from the sessions' file stems."""
    used: dict[str, int] = {}
    out = []
    for path in paths:
        stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in path.stem) or "session"
        used[stem] = used.get(stem, 0) + 1
        out.append(stem if used[stem] == 1 else f"{stem}_{used[stem]}")
    return out
