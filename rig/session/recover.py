"""Rewrite a session cut off by a crash into a complete MCAP file.

A crashed file has no footer or summary, so Foxglove and seeking readers refuse
it; a linear read still yields every record before the damaged chunk. This
copies those records (schemas, channels, messages, metadata, attachments) into
a new file with a proper summary. The original is never modified.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from rig.guardian.events import import_guardian_events
from rig.session.reader import SessionError


@dataclass(frozen=True)
class Recovered:
    messages: int
    channels: int
    truncated: bool
    problem: str


def recover(src: str | Path, dst: str | Path) -> Recovered:
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise SessionError(f"{dst}: recovery writes a new file; give another path")
    with src.open("rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise SessionError(f"{src}: not an MCAP file")
    schemas: dict[int, int] = {}
    chans: dict[int, int] = {}
    n = 0
    truncated, problem = False, ""
    with src.open("rb") as fin, dst.open("wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile="rig", library="rig-recover")
        try:
            for rec in StreamReader(fin, skip_magic=False).records:
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in chans:
                    chans[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), rec.metadata
                    )
                elif isinstance(rec, Message) and rec.channel_id in chans:
                    w.add_message(
                        chans[rec.channel_id],
                        rec.log_time,
                        rec.data,
                        rec.publish_time,
                        rec.sequence,
                    )
                    n += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, Attachment):
                    w.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
        except (McapError, EOFError, ValueError, OSError, struct.error) as e:
            truncated, problem = True, f"{type(e).__name__}: {e}"
        n += import_guardian_events(w, src)  # what the guardian did after a crash
        w.finish()
    return Recovered(n, len(chans), truncated, problem)
