"""summary.json: what a run did, per session and in total."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from rig.annotate.options import Options

SEQS_LISTED = 100


@dataclass
class SessionStats:
    """Counters one session's stages add to as they go."""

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
    # frames the camera dropped (the sweep's `dropped_before`): seq of the frame after each of
    # the first SEQS_LISTED gaps (the summary lists no more, and a long session may have many)
    camera_drops: int = 0
    camera_drop_seqs: list[int] = field(default_factory=list)

    def camera_drop(self, seq: int, dropped: int) -> None:
        self.camera_drops += dropped
        if len(self.camera_drop_seqs) < SEQS_LISTED:
            self.camera_drop_seqs.append(seq)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "name": self.name,
            "frames": self.frames,
            "frames_by_label": dict(self.frames_by_label),
            "frames_by_image_check": dict(self.frames_by_image),
            "frames_dropped_by_camera": self.camera_drops,
            "dropped_before_seqs": self.camera_drop_seqs[:SEQS_LISTED],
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


@dataclass(frozen=True)
class RunResult:
    """What the export stage hands to the summary."""

    pose: bool
    splits: dict[str, int]
    coverage: dict[str, Any]  # rig.coverage figures (Exporter.coverage_summary)
    files: dict[str, Any]
    removed: list[str]
    accuracy: dict[str, Any] | None
    warnings: list[str] = field(default_factory=list)  # about the whole dataset


def build_summary(
    opts: Options, sessions: list[SessionStats], run: RunResult, elapsed: float
) -> dict[str, Any]:
    from rig import __version__ as version

    dropped: Counter[str] = Counter()
    unpaired: Counter[str] = Counter()
    by_label: Counter[str] = Counter()
    by_image: Counter[str] = Counter()
    for s in sessions:
        dropped.update(s.dropped)
        unpaired.update(s.unpaired)
        by_label.update(s.frames_by_label)
        by_image.update(s.frames_by_image)
    seen = sum(s.pairs_seen for s in sessions)
    kept = sum(s.kept for s in sessions)
    frames = sum(s.frames for s in sessions)
    out: dict[str, Any] = {
        "software": {"name": "rig", "version": version},
        "dataset": str(opts.out),
        "task": "pose" if run.pose else "detect",
        "frames": frames,
        "frames_by_label": dict(by_label),
        "frames_by_image_check": dict(by_image),
        "frames_dropped_by_camera": sum(s.camera_drops for s in sessions),
        "pairs_seen": seen,
        "pairs_kept": kept,
        "pairs_dropped": seen - kept,
        "dropped_by_reason": dict(dropped),
        "frames_unpaired_by_reason": dict(unpaired),
        "splits": dict(run.splits),
        "split_fractions": {k: round(v / kept, 4) if kept else 0.0 for k, v in run.splits.items()},
        "coverage": run.coverage,
        "timing": {
            "seconds": round(elapsed, 3),
            "pairs_per_s": round(seen / elapsed, 1) if elapsed > 0 else None,
            "frames_per_s": round(frames / elapsed, 1) if elapsed > 0 else None,
            "workers": opts.workers,
            "executor": opts.executor,
        },
        "options": {
            "box": opts.box,
            "split": list(opts.split),
            "split_by": opts.split_by,
            "seed": opts.seed,
            "dedup_px": opts.dedup.px,
            "dedup_mm": opts.dedup.mm,
            "calibrate": opts.calibrate,
            "light": opts.light,
        },
        "warnings": list(run.warnings),
        "sessions": [s.to_dict() for s in sessions],
        "files": run.files,
        "removed_from_previous_export": run.removed,
    }
    if run.accuracy is not None:
        out["accuracy"] = run.accuracy
    return out
