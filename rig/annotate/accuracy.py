"""Labels against /sim/truth (simulated sessions): the figures issue 5 item 9 asks for.

The label belongs to the white frame (the training image), so it is compared with
the white frame's truth. The raw UV detections are compared with the UV frame's
truth too (detector accuracy without any motion between the frames).

Bounded for long sessions: errors and IoUs are kept as packed float64 arrays (8
bytes a pair, the exact percentiles of an hour's 54,000 pairs in under 3 MB), the
examples capped; nothing per pair is held as a Python object.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from typing import Any

import numpy as np

from rig.annotate.boxes import iou
from rig.annotate.keypoints import Keypoints


def _values() -> array[float]:
    return array("d")


def _stats(xs: Sequence[float]) -> dict[str, float | int]:
    if not len(xs):
        return {"n": 0}
    a = np.asarray(xs, np.float64)
    return {
        "n": int(a.size),
        "median": round(float(np.median(a)), 4),
        "mean": round(float(a.mean()), 4),
        "p1": round(float(np.percentile(a, 1)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
        "min": round(float(a.min()), 4),
    }


def _iou_stats(xs: Sequence[float]) -> dict[str, float | int]:
    """_stats, and how many boxes fall below the IoU 0.9 and 0.8 marks."""
    out = _stats(xs)
    if len(xs):
        a = np.asarray(xs, np.float64)
        out["below_0_9"] = int((a < 0.9).sum())
        out["below_0_8"] = int((a < 0.8).sum())
    return out


def _visible(truth: dict[str, Any] | None) -> list[tuple[int, float, float]]:
    if not truth:
        return []
    return [
        (i, float(k[0]), float(k[1]))
        for i, k in enumerate(truth.get("keypoints_px") or [])
        if len(k) >= 3 and k[2] == 2
    ]


def _align(
    points: Sequence[tuple[float, float, int]], k_truth: int
) -> list[tuple[float, float, int]]:
    """Our keypoints indexed like the truth's (a grasp-only truth has one keypoint: our last)."""
    pts = list(points)
    if k_truth == len(pts):
        return pts
    if k_truth == 1:
        return pts[-1:]
    return pts + [(0.0, 0.0, 0)] * (k_truth - len(pts))


class Accuracy:
    def __init__(self, dedup_threshold_px: float, kp_tol_px: float = 3.0) -> None:
        self.thr = dedup_threshold_px
        self.kp_tol = kp_tol_px
        self.grasp_err = _values()
        self.grasp_err_kept = _values()
        self.grasp_err_uv = _values()
        self.grasp_err_uninterpolated = _values()
        self.box_iou = _values()
        self.box_iou_kept = _values()
        self.square_iou = _values()
        self.kp_correct = 0
        self.kp_wrong = 0
        self.kp_missed = 0
        self.kp_visible = 0
        self.kp_index_ok = 0
        self.uv_frames = 0
        self.hidden_frames = 0
        self.hidden_violations = 0
        self.hidden_kp_checked = 0
        self.hidden_kp_violations = 0
        self.label_on_hidden = 0
        self.unlabelled_with_ink = 0
        self.moved_total = 0
        self.moved_kept = 0
        self.static_total = 0
        self.static_dropped = 0
        self.static_kept_other = 0
        self._last_kept_truth: list[tuple[int, float, float]] | None = None
        self.examples: list[dict[str, Any]] = []
        self.hidden_examples: list[Any] = []

    # --- per UV frame: detector and hidden ink -------------------------------------------

    def uv_frame(self, truth: dict[str, Any] | None, kp: Keypoints | None, n_markers: int) -> None:
        if not truth:
            return
        self.uv_frames += 1
        vis = _visible(truth)
        tk = truth.get("keypoints_px") or []
        ours = _align(kp.points if kp else [], len(tk)) if tk else []
        if not vis:
            self.hidden_frames += 1
            if n_markers > 0:
                self.hidden_violations += 1
                if len(self.hidden_examples) < 20:
                    self.hidden_examples.append(truth.get("seq"))
        for i, k in enumerate(tk):
            if len(k) >= 3 and k[2] != 2:
                self.hidden_kp_checked += 1
                if i < len(ours) and ours[i][2] > 0:
                    self.hidden_kp_violations += 1
        g = truth.get("grasp_px")
        if g and kp is not None and kp.grasp is not None:
            self.grasp_err_uv.append(math.hypot(kp.grasp[0] - g[0], kp.grasp[1] - g[1]))

    # --- per pair ------------------------------------------------------------------------

    def pair(
        self,
        truth_w: dict[str, Any] | None,
        grasp: tuple[float, float] | None,
        keypoints: Sequence[tuple[float, float, int]] | None,
        box: Sequence[float] | None,
        square: Sequence[float] | None,
        kept: bool,
        keep_reason: str,
        raw_grasp: tuple[float, float] | None = None,
    ) -> None:
        if not truth_w:
            return
        g = truth_w.get("grasp_px")
        if g and grasp is not None:
            e = math.hypot(grasp[0] - g[0], grasp[1] - g[1])
            self.grasp_err.append(e)
            if kept:
                self.grasp_err_kept.append(e)
            if raw_grasp is not None:
                self.grasp_err_uninterpolated.append(
                    math.hypot(raw_grasp[0] - g[0], raw_grasp[1] - g[1])
                )
            if e > 2.0 and len(self.examples) < 20:
                self.examples.append({"seq": truth_w.get("seq"), "grasp_error_px": round(e, 3)})
        elif not g and grasp is not None:
            self.label_on_hidden += 1
        elif g and grasp is None:
            self.unlabelled_with_ink += 1
        tb = truth_w.get("box_px")
        if tb and box is not None:
            v = iou(box, tb)
            self.box_iou.append(v)
            if kept:
                self.box_iou_kept.append(v)
        if tb and square is not None:
            self.square_iou.append(iou(square, tb))
        vis = _visible(truth_w)
        tk = truth_w.get("keypoints_px") or []
        if keypoints is not None and grasp is not None and tk:
            ours = _align(keypoints, len(tk))
            placed = [
                (j, float(k[0]), float(k[1])) for j, k in enumerate(tk) if len(k) >= 3 and k[2] > 0
            ]
            for i, x, y in vis:
                self.kp_visible += 1
                if i >= len(ours) or ours[i][2] == 0:
                    self.kp_missed += 1
                    continue
                ox, oy = ours[i][0], ours[i][1]
                if math.hypot(ox - x, oy - y) <= self.kp_tol:
                    self.kp_correct += 1
                else:
                    self.kp_wrong += 1
                # the index is right when the truth keypoint nearest to ours is the same one
                nearest = min(placed, key=lambda p: math.hypot(ox - p[1], oy - p[2]))[0]
                self.kp_index_ok += int(nearest == i)
        # dedup against truth: displacement of the truth keypoints since the last kept pair
        if grasp is None:
            return
        if not vis:  # a kept pair with no truth to compare: the next one cannot be judged
            if kept:
                self._last_kept_truth = None
            return
        last = self._last_kept_truth
        if last is None:
            moved = math.inf
        else:
            lk = {i: (x, y) for i, x, y in last}
            ds = [math.hypot(x - lk[i][0], y - lk[i][1]) for i, x, y in vis if i in lk]
            moved = max(ds) if ds else math.inf
        if moved > self.thr:
            if math.isfinite(moved):
                self.moved_total += 1
                self.moved_kept += int(kept)
        else:
            self.static_total += 1
            if not kept:
                self.static_dropped += 1
            elif not keep_reason.startswith("moved"):
                self.static_kept_other += 1
        if kept:
            self._last_kept_truth = vis

    def summary(self) -> dict[str, Any]:
        order_n = self.kp_correct + self.kp_wrong
        static_motion = self.static_total - self.static_kept_other
        return {
            "grasp_error_px": _stats(self.grasp_err),
            "grasp_error_px_kept": _stats(self.grasp_err_kept),
            "grasp_error_px_uv_frame": _stats(self.grasp_err_uv),
            "grasp_error_px_without_motion_compensation": _stats(self.grasp_err_uninterpolated),
            "box_iou": _iou_stats(self.box_iou),
            "box_iou_kept": _iou_stats(self.box_iou_kept),
            "square_box_iou": _iou_stats(self.square_iou),
            "keypoints": {
                "visible": self.kp_visible,
                "correct": self.kp_correct,
                "wrong": self.kp_wrong,
                "missed": self.kp_missed,
                "order_accuracy": round(self.kp_index_ok / order_n, 5) if order_n else None,
                "within_tolerance": round(self.kp_correct / order_n, 5) if order_n else None,
                "index_correct": self.kp_index_ok,
                "recall": round(self.kp_correct / self.kp_visible, 5) if self.kp_visible else None,
                "tolerance_px": self.kp_tol,
            },
            "hidden_ink": {
                "uv_frames": self.uv_frames,
                "frames_with_all_ink_hidden": self.hidden_frames,
                "markers_found_on_those": self.hidden_violations,
                "seqs_with_markers_found": self.hidden_examples,
                "hidden_keypoints_checked": self.hidden_kp_checked,
                "hidden_keypoints_labelled": self.hidden_kp_violations,
                "labels_where_white_truth_has_no_grasp": self.label_on_hidden,
                "pairs_unlabelled_with_ink_visible": self.unlabelled_with_ink,
            },
            "dedup_vs_truth": {
                "threshold_px": self.thr,
                "moved_more_than_threshold": self.moved_total,
                "of_those_kept": self.moved_kept,
                "kept_fraction_of_moved": round(self.moved_kept / self.moved_total, 5)
                if self.moved_total
                else None,
                "not_moved": self.static_total,
                "of_those_dropped": self.static_dropped,
                "dropped_fraction_of_not_moved": round(self.static_dropped / self.static_total, 5)
                if self.static_total
                else None,
                "not_moved_kept_for_rig_state_or_scene": self.static_kept_other,
                "dropped_fraction_of_not_moved_excluding_state_keeps": round(
                    self.static_dropped / static_motion, 5
                )
                if static_motion
                else None,
            },
            "examples_over_2px": self.examples,
        }
