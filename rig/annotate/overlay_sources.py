"""What the overlays draw from, streamed so that memory does not grow with the session.

- `PairRows`: the dataset's pairs of one session (manifest.csv, then dropped.csv),
  found by white or UV seq. Only three integers per pair are held (the seq and the
  row's byte offset in its file, in numpy arrays); a row is read back from disk when
  its image is drawn.
- `SessionImages`: the session's images in the order the overlays stamp them
  (image timestamp, then seq), each with its `/sim/truth` record. One pass over the
  session (`ImageIndex`: annotation's own pass, or one of its own) keeps (timestamp,
  seq) of every image as numpy arrays (16 bytes an image) and spools each truth row
  to a temporary file, read back by offset when its image is drawn.

Both give exactly what `rig.annotate.tables.read_dataset` and `rig.session.read`
give the same rows (the pandas tables a notebook loads), without holding them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
from array import array
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from rig.annotate.tables import DatasetError
from rig.session import channels
from rig.session.reader import SessionReader

_I64 = np.int64


def as_float(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return None if f != f else f


def as_int(v: Any) -> int | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, int):
        return v
    if isinstance(v, float) and math.isfinite(v) and v == int(v):
        return int(v)
    if isinstance(v, str) and v.strip():
        try:
            return int(v)
        except ValueError:
            return None
    return None


# --- the dataset's CSV rows ----------------------------------------------------------------


def _records(fh: IO[bytes]) -> Iterator[tuple[int, bytes]]:
    """(byte offset, bytes) of each CSV record, a quoted field's newlines included."""
    while True:
        at = fh.tell()
        line = fh.readline()
        if not line:
            return
        while line.count(b'"') % 2:  # inside a quoted field: the record goes on
            more = fh.readline()
            if not more:
                break
            line += more
        yield at, line


def _parse(raw: bytes, path: Path) -> list[str]:
    try:
        return next(csv.reader(io.StringIO(raw.decode("utf-8"), newline="")), [])
    except (UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"{path}: not a table rig wrote ({e})") from None


class _Table:
    """One CSV file of the dataset, open for reading rows back by offset."""

    def __init__(self, path: Path, needed: tuple[str, ...]) -> None:
        if not path.exists():
            raise DatasetError(f"{path}: missing; is {path.parent} a folder `rig annotate` wrote?")
        self.path = path
        self.fh = path.open("rb")
        head = self.fh.readline()
        self.cols = {c: i for i, c in enumerate(_parse(head, path))}
        missing = [c for c in needed if c not in self.cols]
        if missing:
            raise DatasetError(f"{path}: not a table rig wrote (no column {', '.join(missing)})")

    def rows(self) -> Iterator[tuple[int, dict[str, str]]]:
        for at, raw in _records(self.fh):
            vals = _parse(raw, self.path)
            if vals:
                yield at, self._dict(vals)

    def _dict(self, vals: list[str]) -> dict[str, str]:
        return {c: (vals[i] if i < len(vals) else "") for c, i in self.cols.items()}

    def row_at(self, offset: int) -> dict[str, str]:
        self.fh.seek(offset)
        _, raw = next(_records(self.fh))
        return self._dict(_parse(raw, self.path))

    def close(self) -> None:
        self.fh.close()


_MANIFEST = ("image", "session", "white_seq", "uv_seq", "split", "keep_reason", "box_mode")
_DROPPED = ("session", "white_seq", "uv_seq", "reason", "duplicate_of", "detail")


@dataclass(frozen=True)
class _Lookup:
    """seq -> (file, offset) of the first row naming it, as sorted arrays."""

    seqs: np.ndarray
    kept: np.ndarray  # bool: a manifest row (else dropped.csv)
    offsets: np.ndarray

    @classmethod
    def build(cls, seqs: array[int], kept: array[int], offsets: array[int]) -> _Lookup:
        s = np.asarray(seqs, _I64)
        k = np.asarray(kept, bool)
        o = np.asarray(offsets, _I64)
        rank = np.arange(s.size)  # manifest rows first, each file in order: the first wins
        order = np.lexsort((rank, s))
        s, k, o = s[order], k[order], o[order]
        first = np.ones(s.size, bool)
        first[1:] = s[1:] != s[:-1]
        return cls(s[first], k[first], o[first])

    def find(self, seq: int) -> tuple[bool, int] | None:
        i = int(np.searchsorted(self.seqs, seq))
        if i < self.seqs.size and int(self.seqs[i]) == seq:
            return bool(self.kept[i]), int(self.offsets[i])
        return None


class PairRows:
    """The dataset rows of one session's pairs, by the seq of either frame."""

    def __init__(self, root: Path, session: str) -> None:
        self.root = root
        self.manifest = _Table(root / "manifest.csv", _MANIFEST)
        try:
            self.dropped = _Table(root / "dropped.csv", _DROPPED)
        except DatasetError:
            self.manifest.close()
            raise
        cols: dict[str, tuple[array[int], array[int], array[int]]] = {
            r: (array("q"), array("b"), array("q")) for r in ("white_seq", "uv_seq")
        }
        self.pairs = 0
        for kept, table in ((1, self.manifest), (0, self.dropped)):
            for at, row in table.rows():
                if row["session"] != session:
                    continue
                self.pairs += 1
                for role, (seqs, ks, offs) in cols.items():
                    s = as_int(row[role])
                    if s is not None:
                        seqs.append(s)
                        ks.append(kept)
                        offs.append(at)
        self.white = _Lookup.build(*cols["white_seq"])
        self.uv = _Lookup.build(*cols["uv_seq"])

    def row(self, role: str, seq: int) -> tuple[bool, dict[str, str]] | None:
        """(kept, the row) of the pair whose `role` ("white" or "uv") frame is seq."""
        hit = (self.white if role == "white" else self.uv).find(seq)
        if hit is None:
            return None
        kept, at = hit
        return kept, (self.manifest if kept else self.dropped).row_at(at)

    def close(self) -> None:
        self.manifest.close()
        self.dropped.close()

    def __enter__(self) -> PairRows:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the session's images and truth -----------------------------------------------------------


_TRUTH_SPLIT = {
    "grasp_px": ("grasp_x", "grasp_y"),
    "box_px": ("box_x0", "box_y0", "box_x1", "box_y1"),
}


def truth_row(d: dict[str, Any]) -> dict[str, Any]:
    """A /sim/truth message as a row of rig.session.read's truth table (the fields the
    overlays draw): list fields split into scalar columns, NaN where absent."""
    row: dict[str, Any] = {"light": d.get("light"), "keypoints_px": d.get("keypoints_px")}
    for src, parts in _TRUTH_SPLIT.items():
        v = d.get(src)
        ok = isinstance(v, list) and len(v) == len(parts)
        for k, part in enumerate(parts):
            row[part] = float(v[k]) if ok else math.nan  # type: ignore[index]
    return row


@dataclass(frozen=True)
class ImageRow:
    seq: int
    stamp_ns: int
    truth: dict[str, Any] | None


class ImageIndex:
    """What the overlays need of a session's images, gathered record by record from a
    pass over the session in file order (`add`): (timestamp, seq) of every image, the
    size of every /camera/frame record, and every /sim/truth record's row, spooled to
    an anonymous temporary file (the truth of an hour is tens of MB). `rig annotate`
    feeds it from its own pass, so the overlays never read the session again."""

    TOPICS = (channels.IMAGE, channels.FRAME, channels.TRUTH)

    def __init__(self) -> None:
        # packed 8-byte entries while reading, not Python ints (~36 bytes each)
        self.img_seq, self.img_ns = array("q"), array("q")
        self.frame_seq, self.frame_w, self.frame_h = array("q"), array("d"), array("d")
        self.truth_seq = array("q")  # every truth record, a seq-less one as -1
        self.truth_at = array("q")  # where its row starts in the spool (-1: none)
        self._spool: IO[bytes] | None = None
        self.metadata: dict[str, dict[str, str]] = {}

    def add(self, topic: str, d: dict[str, Any]) -> None:
        if topic == channels.IMAGE:
            s = as_int(d.get("seq"))
            if s is None:
                return
            ts = d.get("timestamp") or {}
            self.img_seq.append(s)
            self.img_ns.append(int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0)))
        elif topic == channels.FRAME:
            s = as_int(d.get("seq"))
            if s is not None:
                self.frame_seq.append(s)
                self.frame_w.append(as_float(d.get("width")) or math.nan)
                self.frame_h.append(as_float(d.get("height")) or math.nan)
        elif topic == channels.TRUTH:  # every truth record counts in the ordinals
            s = as_int(d.get("seq"))
            self.truth_seq.append(-1 if s is None else s)
            if s is None:
                self.truth_at.append(-1)
                return
            if self._spool is None:
                self._spool = tempfile.TemporaryFile()  # noqa: SIM115 (closed by close())
            self.truth_at.append(self._spool.tell())
            self._spool.write(json.dumps(truth_row(d)).encode() + b"\n")

    def row_at(self, offset: int) -> dict[str, Any]:
        """The truth row spooled at `offset`."""
        assert self._spool is not None
        self._spool.seek(offset)
        row: dict[str, Any] = json.loads(self._spool.readline())
        return row

    def close(self) -> None:
        if self._spool is not None:
            self._spool.close()
            self._spool = None


class SessionImages:
    """One session's images in overlay order, with their truth (see the module's doc):
    read from the session file, or from the ImageIndex a pass over it gathered."""

    def __init__(self, path: Path, index: ImageIndex | None = None) -> None:
        self.path = path
        self._own = index is None  # read here: closed here
        if index is None:
            reader = SessionReader(path)
            index = ImageIndex()
            for rec in reader.records(ImageIndex.TOPICS, raw_image_data=True):
                index.add(rec.topic, rec.data)
            index.metadata = reader.metadata()
        self.index = index
        self.metadata = index.metadata
        # one image per seq (the first), one row per /camera/frame record of its seq (an
        # image without one still has its row), in (timestamp, seq) order
        iseq = np.asarray(index.img_seq, _I64)
        ins = np.asarray(index.img_ns, _I64)
        iseq, first = np.unique(iseq, return_index=True)
        ins = ins[first]
        fseq = np.asarray(index.frame_seq, _I64)
        fu, fcount = np.unique(fseq, return_counts=True)
        reps = np.ones(iseq.size, _I64)
        if fu.size:
            pos = np.minimum(np.searchsorted(fu, iseq), fu.size - 1)
            reps = np.where(fu[pos] == iseq, fcount[pos], 1)
        order = np.lexsort((iseq, ins))
        self.seqs = np.repeat(iseq[order], reps[order])
        self.stamps = np.repeat(ins[order], reps[order])
        with_image = np.isin(fseq, iseq)
        self.width = _max(np.asarray(index.frame_w)[with_image])
        self.height = _max(np.asarray(index.frame_h)[with_image])
        # truth: the last record of each seq (as the truth table keyed by seq keeps it)
        tseq = np.asarray(index.truth_seq, _I64)
        self.has_truth = bool((tseq >= 0).any())
        ords = np.arange(tseq.size)
        valid = tseq >= 0
        last = np.lexsort((-ords[valid], tseq[valid]))
        ts_sorted = tseq[valid][last]
        firsts = np.ones(ts_sorted.size, bool)
        firsts[1:] = ts_sorted[1:] != ts_sorted[:-1]
        self._truth_seqs = ts_sorted[firsts]
        self._truth_at = np.asarray(index.truth_at, _I64)[ords[valid][last][firsts]]

    @property
    def images(self) -> int:
        """Distinct image timestamps."""
        return int(np.unique(self.stamps).size)

    def _truth(self, seq: int) -> dict[str, Any] | None:
        i = int(np.searchsorted(self._truth_seqs, seq))
        if i >= self._truth_seqs.size or int(self._truth_seqs[i]) != seq:
            return None
        return self.index.row_at(int(self._truth_at[i]))

    def __iter__(self) -> Iterator[ImageRow]:
        cur: tuple[int, dict[str, Any] | None] | None = None
        for seq, ns in zip(self.seqs.tolist(), self.stamps.tolist(), strict=True):
            if cur is None or cur[0] != seq:
                cur = (seq, self._truth(seq))
            yield ImageRow(seq, ns, cur[1])

    def close(self) -> None:
        if self._own:
            self.index.close()

    def __enter__(self) -> SessionImages:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _max(a: np.ndarray) -> float | None:
    a = a[~np.isnan(a)]
    return float(a.max()) if a.size else None


__all__ = ["ImageIndex", "ImageRow", "PairRows", "SessionImages", "as_float", "as_int", "truth_row"]
