"""The dataset folder: every kept label goes to the YOLO files, the manifest, the
COCO files (with --coco) and the report's samples; every drop to dropped.csv."""

from __future__ import annotations

import base64
from dataclasses import replace
from pathlib import Path
from typing import Any

from rig.annotate.export_coco import CocoWriter
from rig.annotate.export_yolo import DatasetError, ManifestWriter, YoloWriter, prepare_root
from rig.annotate.labels import Label
from rig.annotate.report import Coverage, Reservoir, Sample, contact_sheet
from rig.annotate.source import AnnotateError
from rig.coverage import spec_from_session


class Exporter:
    def __init__(
        self,
        root: Path,
        names: dict[int, str],
        splits: tuple[str, ...],
        pose: bool,
        coco: bool,
        samples: int,
        seed: int,
        sigmas: dict[int, list[float]] | None = None,
    ) -> None:
        try:
            self.removed = prepare_root(root)
        except DatasetError as e:
            raise AnnotateError(str(e)) from None
        self.root = root
        self.yolo = YoloWriter(root, names, splits, pose)
        self.manifest = ManifestWriter(root)
        self.coco = CocoWriter(root, names, splits, sigmas) if coco else None
        self.reservoir = Reservoir(samples, seed)
        self.coverage: Coverage | None = None
        self.coverage_meta: dict[str, dict[str, str]] = {}

    def session(self, metadata: dict[str, dict[str, str]]) -> None:
        """A session begins: the first one's `rig.coverage` record sets the bins."""
        if not self.coverage_meta:
            self.coverage_meta = metadata

    def drop(
        self,
        session: str,
        white_seq: int | None,
        uv_seq: int | None,
        reason: str,
        duplicate_of: str | None = None,
        detail: str = "",
    ) -> None:
        self.manifest.dropped(session, white_seq, uv_seq, reason, duplicate_of, detail)

    def keep(self, label: Label, white_b64: bytes | str, uv_b64: bytes | str | None) -> Label:
        """Writes the label and its image; returns it with its image path set."""
        label = replace(label, image=self.yolo.write(label, base64.b64decode(white_b64 or "")))
        self.manifest.row(label)
        if self.coco is not None:
            self.coco.add(label)
        if self.coverage is None:
            self.coverage = Coverage(
                *spec_from_session(self.coverage_meta, label.width, label.height)
            )
        if label.grasp is not None:
            self.coverage.add(label.grasp, label.camera_height_mm, label.tilt_deg or 0.0)
        self.reservoir.offer(lambda: Sample(label, white_b64 or "", uv_b64))
        return label

    def close(self) -> None:
        self.manifest.close()

    def finish(self) -> dict[str, Any]:
        """data.yaml, COCO files and the report; returns the files written."""
        self.yolo.finish()
        files: dict[str, Any] = {
            "data.yaml": "data.yaml",
            "manifest": "manifest.csv",
            "dropped": "dropped.csv",
        }
        if self.coco is not None:
            files["coco"] = self.coco.finish()
        rep = self.root / "report"
        if contact_sheet(self.reservoir.items, rep / "contact_sheet.png"):
            files["contact_sheet"] = "report/contact_sheet.png"
        if self.coverage is not None and self.coverage.heatmap(rep / "coverage.png"):
            files["coverage_heatmap"] = "report/coverage.png"
        return files

    def coverage_summary(self) -> dict[str, Any]:
        """The coverage figures of the kept pairs (rig.coverage, docs/coverage.md)."""
        if self.coverage is None:
            return {"dataset_coverage": 0.0, "note": "no kept pairs"}
        out = self.coverage.figures().as_dict()
        del out["path_coverage"]  # the dish centre's path is the sweep's to count
        out["bins_definition"] = self.coverage.spec.describe()
        if self.coverage.note:
            out["note"] = self.coverage.note
        return out
