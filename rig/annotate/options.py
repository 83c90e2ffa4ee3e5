"""What a `rig annotate` run was asked to do: one frozen record every stage reads from."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rig.annotate.dedup import DedupConfig
from rig.annotate.markers import DEFAULT_MARKER_RADIUS_MM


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
    executor: str = "process"  # process | thread | inline | dask
    scheduler: str | None = None  # the Dask scheduler's address, with executor "dask"
    coco: bool = False
    light: str = "both"  # both: label and image must agree | image: ignore labels
    catalog: Path | None = None
    dish: str | None = None
    contact_samples: int = 12
    marker_radius_mm: float = DEFAULT_MARKER_RADIUS_MM
    calibrate_frames: int = 40
    keep_uncompensated: bool = False  # keep labels whose motion could not be compensated

    @property
    def want_tight(self) -> bool:
        return self.box in ("auto", "tight")
