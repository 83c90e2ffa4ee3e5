"""Small sessions with many chunks, and an oracle built from mcap's own reader."""

from __future__ import annotations

from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from rig.session import channels
from rig.session.writer import SessionWriter


def write_session(path: Path, n: int = 60, chunk_size: int = 400) -> Path:
    with SessionWriter(path, chunk_size=chunk_size, flush_every_s=1e9) as w:
        w.metadata(channels.META_SESSION, {"software": "rig", "sim": "true"})
        for i in range(n):
            w.write(channels.ROBOT, i * 0.01, {"i": i, "x": float(i), "pad": "r" * (i % 7)})
            if i % 3 == 0:
                w.write(
                    channels.EVENT, i * 0.01, {"t": i * 0.01, "kind": "note", "message": f"m{i}"}
                )
    return path


@dataclass(frozen=True)
class ChunkInfo:
    start: int  # file offset of the chunk record
    end: int  # one past its last byte
    messages: frozenset[tuple[int, int, bytes]]  # (channel, log_time, data)


def chunk_oracle(path: Path) -> list[ChunkInfo]:
    """Chunk extents from the file's own summary (mcap's seeking reader), and each
    chunk's messages decoded by mcap itself: independent of rig.session.scan."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(BytesIO(f.read(ci.chunk_length - 9))))
            msgs = frozenset(
                (r.channel_id, r.log_time, r.data)
                for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, Message)
            )
            out.append(
                ChunkInfo(ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs)
            )
    return out


@pytest.fixture(scope="module")
def small_session(tmp_path_factory) -> Path:
    return write_session(tmp_path_factory.mktemp("s") / "small.mcap")
