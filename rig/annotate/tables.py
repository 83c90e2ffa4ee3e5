"""A dataset written by `rig annotate`, loaded as pandas DataFrames.

manifest.csv (one row per kept pair) and dropped.csv (one row per dropped pair,
with its reason) load with their numeric columns typed and blanks as missing
values, and summary.json as a dict, so a notebook can join a dataset with the
session tables of rig.session.read.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported when a table is loaded: the overlays pass needs only the error
    import pandas as pd

_MANIFEST_INT = ("white_seq", "uv_seq", "class", "keypoints_visible")
_MANIFEST_STR = ("image", "session", "class_name", "split", "box_mode", "interp", "keep_reason")
_DROPPED_INT = ("white_seq", "uv_seq")
_DROPPED_STR = ("session", "reason", "duplicate_of", "detail")


class DatasetError(RuntimeError):
    pass


@dataclass(frozen=True)
class DatasetTables:
    root: Path
    manifest: pd.DataFrame
    dropped: pd.DataFrame
    summary: dict[str, Any]


def _load(path: Path, ints: tuple[str, ...], strs: tuple[str, ...]) -> pd.DataFrame:
    import pandas as pd

    if not path.exists():
        raise DatasetError(f"{path}: missing; is {path.parent} a folder `rig annotate` wrote?")
    dtypes: dict[str, Any] = {c: "Int64" for c in ints}
    dtypes.update({c: "string" for c in strs})
    try:
        df = pd.read_csv(path, dtype=dtypes, keep_default_na=False, na_values=[""])
    except (ValueError, pd.errors.ParserError) as e:
        raise DatasetError(f"{path}: not a table rig wrote ({e})") from None
    for c in strs:
        if c in df.columns:
            df[c] = df[c].fillna("")
    return df


def load_manifest(root: str | Path) -> pd.DataFrame:
    """manifest.csv: one row per kept pair; float columns (grasp, box, heights, t) are
    NaN where the exporter left them blank."""
    return _load(Path(root) / "manifest.csv", _MANIFEST_INT, _MANIFEST_STR)


def load_dropped(root: str | Path) -> pd.DataFrame:
    """dropped.csv: one row per dropped pair; a missing seq is <NA>."""
    return _load(Path(root) / "dropped.csv", _DROPPED_INT, _DROPPED_STR)


def read_dataset(root: str | Path) -> DatasetTables:
    """manifest, dropped and summary of the dataset folder `root`."""
    root = Path(root)
    summary_path = root / "summary.json"
    summary: dict[str, Any] = {}
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text())
        except ValueError as e:
            raise DatasetError(f"{summary_path}: not JSON ({e})") from None
    return DatasetTables(root, load_manifest(root), load_dropped(root), summary)


__all__ = ["DatasetError", "DatasetTables", "load_dropped", "load_manifest", "read_dataset"]
