"""A session as pandas DataFrames, one per channel, for notebooks and exports.

Built on SessionReader's public API (a linear read that survives truncation):
a session cut off by a crash loads everything before the damage, and the result
says so (``truncated``, ``problem``, and a ``TruncatedSessionWarning``).

Every table is indexed by rig time ``t`` in seconds (the clock the rig stamped
with: CLOCK_MONOTONIC on the real rig, virtual time in simulation), taken from
the message's own ``t`` field, or from ``log_time - epoch_ns`` where a message
has none. The ``log_time`` column is the same instant as a UTC date.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from rig.session import channels
from rig.session.reader import SessionReader
from rig.session.scan import Damage

# table name -> topic, in the order exports list them
TABLES: dict[str, str] = {
    "frames": channels.FRAME,
    "robot": channels.ROBOT,
    "guide": channels.GUIDE,
    "tilt": channels.TILT,
    "lights": channels.LIGHTS,
    "events": channels.EVENT,
    "truth": channels.TRUTH,
}

# columns of list fields split into scalar columns (the rest of a list column is kept as is)
_SPLIT: dict[str, dict[str, tuple[str, ...]]] = {
    "truth": {
        "grasp_px": ("grasp_x", "grasp_y"),
        "box_px": ("box_x0", "box_y0", "box_x1", "box_y1"),
        "dish_xy_mm": ("dish_x_mm", "dish_y_mm"),
    }
}

_IMAGE_COLUMNS = ("image_stamp_ns", "image_log_time_ns", "image_format", "image_bytes")


class TruncatedSessionWarning(UserWarning):
    """The session was cut off; the tables hold what came before the damage."""


@dataclass(frozen=True)
class SessionTables:
    """One session read into DataFrames. ``metadata`` is the MCAP metadata records
    (name -> {key: value}, strings as recorded)."""

    path: Path
    metadata: dict[str, dict[str, str]]
    epoch_ns: int
    frames: pd.DataFrame
    robot: pd.DataFrame
    guide: pd.DataFrame
    tilt: pd.DataFrame
    lights: pd.DataFrame
    events: pd.DataFrame
    truth: pd.DataFrame
    truncated: bool = False
    problem: str = ""
    other_topics: dict[str, int] = field(default_factory=dict)
    damaged: list[Damage] = field(default_factory=list)  # skipped spans, by file offset
    orphan_messages: int = 0  # skipped: their channel was defined in a damaged chunk

    def tables(self) -> dict[str, pd.DataFrame]:
        """Every channel table by name, in the order of TABLES."""
        return {name: getattr(self, name) for name in TABLES}

    @property
    def sim(self) -> bool:
        return self.metadata.get(channels.META_SESSION, {}).get("sim", "").lower() == "true"

    def rig_time(self, log_time_ns: int) -> float:
        """Rig time (s) of an MCAP log time (ns)."""
        return (log_time_ns - self.epoch_ns) / 1e9


def epoch_of(metadata: dict[str, dict[str, str]]) -> int:
    """The session's epoch (UTC ns at rig time 0) from its rig.session record; 0 when the
    session predates epochs or was written by a tool that records none."""
    raw = metadata.get(channels.META_SESSION, {}).get("epoch_ns", "")
    try:
        return int(raw)
    except ValueError:
        return 0


def read(path: str | Path, *, images: bool = False) -> SessionTables:
    """Read a session into one DataFrame per channel.

    frames: one row per frame (``/camera/frame``) joined by ``seq`` with its image's
    ``image_stamp_ns`` (the image's own timestamp, what Foxglove pairs annotations
    with), ``image_log_time_ns``, ``image_format`` and ``image_bytes`` (JPEG size);
    with ``images=True`` also ``jpeg``, the image bytes as recorded.
    Raises SessionError when the file is missing or not MCAP."""
    reader = SessionReader(path)
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}
    by_topic = {topic: name for name, topic in TABLES.items()}
    image_rows: list[dict[str, Any]] = []
    other: dict[str, int] = {}
    log_times: dict[str, list[int]] = {name: [] for name in TABLES}
    for rec in reader.records(raw_image_data=True):
        if rec.topic == channels.IMAGE:
            image_rows.append(_image_row(rec.data, rec.log_time_ns, images))
            continue
        name = by_topic.get(rec.topic)
        if name is None:
            other[rec.topic] = other.get(rec.topic, 0) + 1
            continue
        rows[name].append(rec.data)
        log_times[name].append(rec.log_time_ns)
    meta = reader.metadata()
    epoch = epoch_of(meta)
    tables = {name: _table(name, rows[name], log_times[name], epoch) for name in TABLES}
    tables["frames"] = _join_images(tables["frames"], image_rows, images, epoch)
    st = reader.status
    if not st.complete:
        warnings.warn(
            f"{reader.path}: session is {'truncated' if st.truncated else 'damaged'} "
            f"({st.problem}); the tables hold every record that could be read",
            TruncatedSessionWarning,
            stacklevel=2,
        )
    return SessionTables(
        path=reader.path,
        metadata=meta,
        epoch_ns=epoch,
        truncated=st.truncated,
        problem=st.problem,
        other_topics=other,
        damaged=list(st.damaged),
        orphan_messages=st.orphan_messages,
        **tables,
    )


def _image_row(d: dict[str, Any], log_time_ns: int, keep: bool) -> dict[str, Any]:
    ts = d.get("timestamp") or {}
    data = d.get("data") or b""
    raw = data.encode("ascii") if isinstance(data, str) else bytes(data)
    pad = raw[-2:].count(b"=")
    row: dict[str, Any] = {
        "seq": d.get("seq"),
        "image_stamp_ns": int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0)),
        "image_log_time_ns": log_time_ns,
        "image_format": str(d.get("format", "")),
        "image_bytes": len(raw) * 3 // 4 - pad,
    }
    if keep:
        import base64

        row["jpeg"] = base64.b64decode(raw)
    return row


def _columns(name: str) -> list[str]:
    _, schema = channels.SCHEMAS[TABLES[name]]
    cols = list(schema["properties"])
    for src, parts in _SPLIT.get(name, {}).items():
        i = cols.index(src)
        cols[i : i + 1] = list(parts)
    return cols


def _table(name: str, rows: list[dict[str, Any]], log_ns: list[int], epoch: int) -> pd.DataFrame:
    cols = _columns(name)
    df = pd.DataFrame.from_records(rows) if rows else pd.DataFrame()
    for src, parts in _SPLIT.get(name, {}).items():
        if src in df.columns:
            values = [v if isinstance(v, list) and len(v) == len(parts) else None for v in df[src]]
            for k, part in enumerate(parts):
                df[part] = [float(v[k]) if v is not None else float("nan") for v in values]
            df = df.drop(columns=[src])
    for c in cols:
        if c not in df.columns:
            df[c] = pd.Series([None] * len(df), dtype="object" if rows else "float64")
    extra = [c for c in df.columns if c not in cols]
    df = df[[*cols, *extra]]
    log = pd.Series(log_ns, dtype="int64")
    rig_t = (log - epoch) / 1e9
    if "t" in df.columns:
        t = pd.to_numeric(df["t"], errors="coerce").fillna(rig_t)
        df = df.drop(columns=["t"])
    else:
        t = rig_t
    df.insert(0, "log_time", pd.to_datetime(log, unit="ns", utc=True))
    df.index = pd.Index(t.astype("float64"), name="t")
    return df


def _join_images(
    frames: pd.DataFrame, image_rows: list[dict[str, Any]], keep: bool, epoch: int
) -> pd.DataFrame:
    cols = [*_IMAGE_COLUMNS, *(["jpeg"] if keep else [])]
    if image_rows:
        img = pd.DataFrame.from_records(image_rows)
        img = img[img["seq"].notna()].drop_duplicates("seq", keep="first")
        img["seq"] = img["seq"].astype("int64")
    else:
        img = pd.DataFrame({"seq": pd.Series([], dtype="int64")})
    for c in cols:
        if c not in img.columns:
            img[c] = pd.Series([], dtype="object")
    seq = pd.to_numeric(frames["seq"], errors="coerce")
    # outer: an image without its /camera/frame record is still a frame (timed by its log time)
    joined = frames.assign(seq=seq).reset_index().merge(img[["seq", *cols]], on="seq", how="outer")
    no_meta = joined["t"].isna()
    if no_meta.any():
        log_ns = joined.loc[no_meta, "image_log_time_ns"].astype("int64")
        joined.loc[no_meta, "t"] = (log_ns - epoch) / 1e9
        joined.loc[no_meta, "log_time"] = pd.to_datetime(log_ns, unit="ns", utc=True)
    joined = joined.sort_values("seq", kind="stable").set_index("t")
    for c in ("image_stamp_ns", "image_log_time_ns", "image_bytes"):
        joined[c] = joined[c].astype("Int64")
    return joined


def as_records(df: pd.DataFrame, list_columns: Iterable[str] = ()) -> pd.DataFrame:
    """A copy with list cells written as JSON text (for CSV, which has no lists)."""
    out = df.copy()
    found = [c for c in out.columns if out[c].dtype == object and out[c].map(_is_list).any()]
    for c in list_columns or found:
        out[c] = out[c].map(lambda v: json.dumps(v) if _is_list(v) else v)
    return out


def _is_list(v: object) -> bool:
    return isinstance(v, list | tuple)


__all__ = [
    "TABLES",
    "SessionTables",
    "TruncatedSessionWarning",
    "as_records",
    "epoch_of",
    "read",
]
