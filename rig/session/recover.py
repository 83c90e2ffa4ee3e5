"""Rewrite a crashed or damaged session into a complete MCAP file.

A crashed file has no footer or summary, so Foxglove and seeking readers refuse
it; the damage-tolerant scan (rig.session.scan) still yields every record
before the cut and every record of every intact chunk. This copies those
records (schemas, channels, messages, metadata, attachments) into a new file
with a proper summary. The original is never modified, and what could not be
copied is said: in the result, and in a `rig.recovered` metadata record of the
new file, so fresh CRCs never hide that something was lost.

The new file is written beside the output under a temporary name and renamed
into place only when it is whole: an existing output is replaced only if the
caller allows it, and never by a half-written file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from rig.outdir import os_problem
from rig.session.reader import SessionError
from rig.session.scan import MAGIC, Damage, Scanner

META_RECOVERED = "rig.recovered"


@dataclass(frozen=True)
class Recovered:
    messages: int
    channels: int
    truncated: bool  # the source ends before its footer
    problem: str  # what was cut off or skipped, one line; empty when the source was whole
    damaged: tuple[Damage, ...] = field(default=())
    orphan_messages: int = 0  # skipped: their channel was defined in a damaged chunk

    @property
    def complete(self) -> bool:
        return not self.truncated and not self.damaged and not self.orphan_messages


def recover(src: str | Path, dst: str | Path, *, overwrite: bool = False) -> Recovered:
    """Copy what survives of `src` into a complete file at `dst`. Raises SessionError
    (one line) if `dst` exists and not `overwrite`, or on any read/write failure;
    then `dst` is as it was."""
    src, dst = Path(src), Path(dst)
    try:
        same = dst.exists() and src.resolve() == dst.resolve()
    except OSError:
        same = False
    if same:
        raise SessionError(f"{dst}: recovery writes a new file; give another path")
    try:
        with src.open("rb") as f:
            if f.read(8) != MAGIC:
                raise SessionError(f"{src}: not an MCAP file")
    except OSError as e:
        raise SessionError(f"{src}: cannot read: {e.strerror or e}") from None
    if dst.is_dir():
        raise SessionError(f"{dst}: is a folder; give a file name")
    if dst.exists() and not overwrite:
        raise SessionError(f"{dst} exists; pass --force to replace it")
    folder = dst.parent if str(dst.parent) else Path(".")
    if not folder.is_dir():
        raise SessionError(f"{folder}: no such folder")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise SessionError(os_problem(e, folder)) from None
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as fout:
            result = _copy(src, fout)
            fout.flush()
            os.fsync(fout.fileno())
        os.replace(tmp, dst)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise SessionError(os_problem(e, dst)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return result


def _copy(src: Path, fout: object) -> Recovered:
    scanner = Scanner(src)
    schemas: dict[int, int] = {}
    chans: dict[int, int] = {}
    fallback: tuple[dict[int, Schema], dict[int, Channel]] | None = None
    n = orphans = 0
    w = Writer(fout, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
    w.start(profile="rig", library="rig-recover")

    def channel(rec: Channel, schema_src: dict[int, Schema] | None = None) -> None:
        if rec.schema_id and rec.schema_id not in schemas and schema_src:
            s = schema_src.get(rec.schema_id)
            if s is not None:
                schemas[s.id] = w.register_schema(s.name, s.encoding, s.data)
        chans[rec.id] = w.register_channel(
            rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), rec.metadata
        )

    try:
        for rec in scanner.records():
            if isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in chans:
                channel(rec)
            elif isinstance(rec, Message):
                if rec.channel_id not in chans:
                    if fallback is None:
                        fallback = scanner.summary_channels()
                    c = fallback[1].get(rec.channel_id)
                    if c is None:
                        orphans += 1
                        continue
                    channel(c, fallback[0])
                w.add_message(
                    chans[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence
                )
                n += 1
            elif isinstance(rec, Metadata) and rec.name != META_RECOVERED:
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    except OSError as e:
        raise SessionError(f"{src}: cannot read: {e.strerror or e}") from None
    rep = scanner.report
    parts = [f"{len(rep.damage)} damaged span(s) skipped: " + "; ".join(map(str, rep.damage))]
    if not rep.damage:
        parts = []
    if orphans:
        parts.append(f"{orphans} messages skipped: their channel was defined in a damaged chunk")
    if rep.cut_off:
        parts.append(rep.cut_off)
    result = Recovered(
        n, len(chans), not rep.complete, "; ".join(parts), tuple(rep.damage), orphans
    )
    w.add_metadata(
        META_RECOVERED,
        {
            "source": src.name,
            "complete": "true" if result.complete else "false",
            "messages": str(n),
            "cut_off": rep.cut_off,
            "damaged": "; ".join(map(str, rep.damage)),
            "orphan_messages": str(orphans),
        },
    )
    w.finish()
    return result
