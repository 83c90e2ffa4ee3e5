"""A linear MCAP scan that survives damage and says where it is.

mcap's StreamReader stops at the first bad byte and names no offset. This scan
frames records itself (opcode, length) over a memory map, verifies every
chunk's CRC of its uncompressed records, and on damage skips that record: when
its length field can be trusted the next record follows it; when the framing
itself is lost it searches forward for the next chunk whose CRC verifies (a
false match would need a 32-bit CRC to agree by chance). Every record of every
intact chunk is yielded, in file order, and each damaged span is reported by
file offset.

What no CRC protects (records outside chunks: metadata, attachments, the
message indexes) is parsed with bounds checks; damage there is reported when it
breaks the parse, and cannot be seen when it does not.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # opcode, record length
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_FOOTER_LEN = 20
_MESSAGE_FIXED = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MAX_CHUNK_BYTES = 1 << 31  # a damaged size field must not make us allocate without bound
_COMPRESSIONS = ("", "zstd", "lz4")
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
# Every record outside a chunk is parsed, so that a length field is confirmed by the
# fields it holds; the ones a reader uses are yielded.
_READERS: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.METADATA: Metadata,
    Opcode.ATTACHMENT: Attachment,
    Opcode.DATA_END: DataEnd,
    Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.STATISTICS: Statistics,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
}
_YIELDED = frozenset(
    {Opcode.HEADER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.ATTACHMENT}
)
_NAMES = {int(o): o.name.lower() for o in Opcode}


@dataclass(frozen=True)
class Damage:
    """A span of the file that could not be read: `offset` is where the damaged
    record starts (its opcode byte), `length` how many bytes were skipped."""

    offset: int
    length: int
    what: str  # "chunk", "record", "framing", "tail"
    detail: str

    def __str__(self) -> str:
        return f"{self.what} at offset {self.offset} ({self.length} bytes): {self.detail}"


@dataclass
class ScanReport:
    complete: bool = False  # a footer and the closing magic were read
    end_offset: int = 0  # where reading stopped
    cut_off: str = ""  # why the file ends before its footer, if it does
    damage: list[Damage] = field(default_factory=list)
    chunks: int = 0
    chunks_ok: int = 0
    orphan_messages: int = 0  # messages whose Channel record was lost to damage


@dataclass(frozen=True)
class MessagePos:
    """Where one message's data lies: `chunk` is the file offset of its chunk record
    (-1 for a message outside any chunk, whose `offset` is then in the file itself),
    `offset` where its data starts in the decompressed chunk, `length` its bytes."""

    chunk: int
    offset: int
    length: int


class _Bad(Exception):
    """A record's body does not parse."""


def _parse(cls: Any, body: bytes | memoryview) -> tuple[Any, bool]:
    """(record, whether its fields use exactly the record's length)."""
    stream = ReadDataStream(BytesIO(body))
    try:
        rec = cls.read(stream)
    except (McapError, EOFError, ValueError, struct.error, UnicodeDecodeError, MemoryError) as e:
        raise _Bad(f"{type(e).__name__}: {e}") from None
    except Exception as e:  # mcap's record readers raise what their parsing raises
        raise _Bad(f"{type(e).__name__}: {e}") from None
    return rec, stream.count == len(body)


def _chunk_at(mm: mmap.mmap | bytes, pos: int, length: int) -> tuple[Chunk, int, int, bool]:
    """The chunk record at `pos`, its fields parsed from the map: the Chunk without its
    data (`data` is b"": the compressed bytes stay in the map), where that data starts
    and its length, and whether the fields use exactly the record's length."""
    body = pos + 9
    if length < _CHUNK_FIXED.size + 8:
        raise _Bad("chunk record shorter than its fixed fields")
    start, end, usize, crc, clen = _CHUNK_FIXED.unpack_from(mm, body)
    at = body + _CHUNK_FIXED.size
    if at + clen + 8 > body + length:
        raise _Bad("chunk fields run past the record")
    try:
        compression = bytes(mm[at : at + clen]).decode("utf-8")
    except UnicodeDecodeError:
        raise _Bad("chunk compression name is not text") from None
    (dlen,) = struct.unpack_from("<Q", mm, at + clen)
    data_at = at + clen + 8
    if data_at + dlen > body + length:
        raise _Bad("chunk data runs past the record")
    chunk = Chunk(
        compression=compression,
        data=b"",
        message_end_time=end,
        message_start_time=start,
        uncompressed_crc=crc,
        uncompressed_size=usize,
    )
    return chunk, data_at, dlen, data_at + dlen == body + length


def _chunk_data(
    mm: mmap.mmap | bytes, pos: int, length: int, check_crc: bool = True
) -> tuple[bytes, bool]:
    """The records of the chunk record at `pos`, decompressed straight from the map (a
    copy of the compressed bytes would cost as much memory again, per chunk) and
    checked against the chunk's CRC; and whether its fields use exactly the record's
    length. Raises _Bad."""
    chunk, data_at, dlen, exact = _chunk_at(mm, pos, length)
    if chunk.uncompressed_size > _MAX_CHUNK_BYTES:
        raise _Bad(f"implausible uncompressed size {chunk.uncompressed_size}")
    # the views are released before returning: an exported buffer keeps a map open
    with memoryview(mm) as whole, whole[data_at : data_at + dlen] as src:
        data = _decompress(chunk, src)
    if len(data) != chunk.uncompressed_size:
        raise _Bad(f"decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}")
    if check_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise _Bad(
                f"CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {crc:#010x})"
            )
    return data, exact


def _decompress(chunk: Chunk, src: memoryview) -> bytes:
    try:
        if chunk.compression == "zstd":
            import zstandard

            data: bytes = zstandard.ZstdDecompressor().decompress(
                src, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "lz4":
            import lz4.frame  # type: ignore[import-untyped]

            data = lz4.frame.decompress(src)
        elif chunk.compression == "":
            data = bytes(src)
        else:
            raise _Bad(f"unknown compression {chunk.compression!r}")
    except _Bad:
        raise
    except Exception as e:  # zstd/lz4 raise their own error types on garbage
        raise _Bad(f"does not decompress ({type(e).__name__}: {e})") from None
    return data


# A chunk's records, framed: a message as (where its record starts, its length), the
# rest (schemas, channels) parsed.
_Item = tuple[int, int] | McapRecord


def _frame_chunk(data: bytes) -> list[_Item]:
    """Every record of a decompressed chunk framed, before any is yielded (a chunk is
    read whole or not at all); raises _Bad. Messages are only located here: each is
    copied out as it is yielded, so that a chunk's messages are not all held at once
    beside the chunk."""
    out: list[_Item] = []
    view = memoryview(data)
    pos = 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise _Bad("a record inside the chunk is cut off")
        opcode, length = _HEAD.unpack_from(view, pos)
        if pos + 9 + length > len(data):
            raise _Bad("a record inside the chunk runs past its end")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_FIXED.size:
                raise _Bad("a message inside the chunk is shorter than its fixed fields")
            out.append((pos, length))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(_parse(_READERS[opcode], view[pos + 9 : pos + 9 + length])[0])
        pos += 9 + length
    return out


def _message_at(data: bytes, pos: int, length: int) -> Message:
    """The message record at `pos` of a framed chunk, its payload copied once (unpacked
    here rather than by Message.read, which copies it three times)."""
    channel, seq, log_time, publish_time = _MESSAGE_FIXED.unpack_from(data, pos + 9)
    return Message(
        channel_id=channel,
        sequence=seq,
        log_time=log_time,
        publish_time=publish_time,
        data=data[pos + 9 + _MESSAGE_FIXED.size : pos + 9 + length],
    )


class Scanner:
    """Iterate `records()` once; `report` then says what was damaged or missing."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.report = ScanReport()
        # Where the message last yielded lies (see MessagePos): what a process on
        # another machine needs to read that one message again without scanning.
        self.position: MessagePos | None = None

    def records(self) -> Iterator[McapRecord]:
        with self.path.open("rb") as f:
            size = f.seek(0, 2)
            if size < len(MAGIC):
                self.report.cut_off = f"only {size} bytes"
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                yield from self._scan(mm, size)

    def summary_channels(self) -> tuple[dict[int, Schema], dict[int, Channel]]:
        """Schemas and channels from the summary section of a complete file whose
        summary CRC verifies: they name the channels of messages whose own Channel
        record was in a damaged chunk."""
        schemas: dict[int, Schema] = {}
        chans: dict[int, Channel] = {}
        try:
            with self.path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                size = len(mm)
                foot = size - len(MAGIC) - 9 - _FOOTER_LEN
                if foot < len(MAGIC) or mm[size - len(MAGIC) :] != MAGIC:
                    return schemas, chans
                opcode, length = _HEAD.unpack_from(mm, foot)
                if opcode != Opcode.FOOTER or length != _FOOTER_LEN:
                    return schemas, chans
                start, _, crc = struct.unpack_from("<QQI", mm, foot + 9)
                if not len(MAGIC) <= start < foot:
                    return schemas, chans
                if crc and zlib.crc32(mm[start : foot + 9 + 16]) != crc:
                    return schemas, chans
                pos = start
                while pos + 9 <= foot:
                    opcode, length = _HEAD.unpack_from(mm, pos)
                    body = mm[pos + 9 : pos + 9 + length]
                    if opcode == Opcode.SCHEMA:
                        s = _parse(Schema, body)[0]
                        schemas[s.id] = s
                    elif opcode == Opcode.CHANNEL:
                        c = _parse(Channel, body)[0]
                        chans[c.id] = c
                    pos += 9 + length
        except (OSError, ValueError, _Bad, struct.error):
            return {}, {}
        return schemas, chans

    # --- the scan ----------------------------------------------------------------------------

    def _scan(self, mm: mmap.mmap, size: int) -> Iterator[McapRecord]:
        rep = self.report
        pos = len(MAGIC)
        # The end of the last record whose length field we could confirm (it parsed to
        # exactly that length, or a chunk's CRC verified): when framing is lost later, a
        # wrong length may have carried us past a good chunk, so search from here.
        anchor = pos
        yielded: set[int] = set()
        tail = _tail_offsets(mm, size)
        released = 0
        while True:
            rep.end_offset = pos
            if pos - released >= _RELEASE_BYTES:
                released = _release(mm, released, min(pos, anchor))
            if pos == size:
                rep.cut_off = f"the file ends at offset {pos} without a footer"
                return
            opcode, length = _HEAD.unpack_from(mm, pos) if pos + 9 <= size else (0, 0)
            end = pos + 9 + length
            if pos + 9 > size or opcode not in _KNOWN_OPCODES or opcode == 0 or end > size:
                nxt = self._lost_framing(mm, pos, anchor, size, yielded, tail)
                if nxt is None:
                    return
                pos = anchor = nxt
                continue
            body = mm[pos + 9 : end] if opcode != Opcode.CHUNK else b""
            try:
                if opcode == Opcode.CHUNK:
                    rep.chunks += 1
                    data, exact = _chunk_data(mm, pos, length)
                    items = _frame_chunk(data)
                    rep.chunks_ok += 1
                    yielded.add(pos)
                    if exact:
                        # the chunk is in memory: its pages in the map can go now
                        anchor = end
                        released = _release(mm, released, end)
                    for r in items:
                        if isinstance(r, tuple):
                            at, n = r
                            msg = _message_at(data, at, n)
                            self.position = MessagePos(
                                pos, at + 9 + _MESSAGE_FIXED.size, len(msg.data)
                            )
                            yield msg
                            del msg  # held by nothing here once the reader is done with it
                        else:
                            yield r
                    del data, items
                elif opcode == Opcode.MESSAGE:  # an unchunked file
                    try:
                        msg = Message.read(ReadDataStream(BytesIO(body)), length)
                    except (McapError, EOFError, ValueError, struct.error) as e:
                        raise _Bad(f"{type(e).__name__}: {e}") from None
                    exact = True
                    self.position = MessagePos(-1, pos + 9 + _MESSAGE_FIXED.size, len(msg.data))
                    yield msg
                else:
                    rec, exact = _parse(_READERS[opcode], body)
                    if opcode in _YIELDED:
                        yield rec
                    if opcode == Opcode.FOOTER:
                        if mm[end : end + len(MAGIC)] == MAGIC:
                            rep.complete = True
                            rep.end_offset = end + len(MAGIC)
                        else:
                            rep.damage.append(
                                Damage(end, size - end, "tail", "no closing magic after the footer")
                            )
                        return
                if exact:
                    anchor = end
            except _Bad as e:
                what = "chunk" if opcode == Opcode.CHUNK else "record"
                name = "" if what == "chunk" else f"{_NAMES.get(opcode, 'unknown')} "
                rep.damage.append(Damage(pos, 9 + length, what, f"{name}{e}"))
            pos = end

    def _lost_framing(
        self, mm: mmap.mmap, pos: int, anchor: int, size: int, done: set[int], tail: list[int]
    ) -> int | None:
        """No valid record at `pos`: where to go on (the next intact chunk, else the
        summary of a file that still has its footer), recording the damage; None when
        nothing readable follows (the file was cut off, or its tail is garbage)."""
        rep = self.report
        opcode, length = _HEAD.unpack_from(mm, pos) if pos + 9 <= size else (0, 0)
        nxt = self._resync(mm, anchor, size, done)
        if nxt is None:
            # A file that still ends with its footer was damaged, not cut off: skip to
            # the end of its data section and read the summary.
            nxt = next((t for t in tail if t > pos), None)
        if nxt is not None:
            rep.damage.append(
                Damage(
                    anchor,
                    nxt - anchor,
                    "framing",
                    f"no valid record at offset {pos} (opcode {opcode:#04x}, length "
                    f"{length}); resumed at offset {nxt}",
                )
            )
            return nxt
        if pos + 9 > size:
            rep.cut_off = f"the file ends inside a record header at offset {pos}"
        elif opcode in _KNOWN_OPCODES and opcode != 0 and pos + 9 + length > size:
            rep.cut_off = (
                f"the file ends inside a {_NAMES.get(opcode, 'record')} record at offset "
                f"{pos} ({size - pos} of {9 + length} bytes)"
            )
        else:
            rep.damage.append(Damage(pos, size - pos, "tail", "no readable record from here on"))
            rep.cut_off = f"unreadable from offset {pos}"
        return None

    def _resync(self, mm: mmap.mmap, start: int, size: int, done: set[int]) -> int | None:
        """Offset of the next chunk at or after `start`, not yet read, whose CRC verifies."""
        pos = start
        while True:
            pos = mm.find(bytes([Opcode.CHUNK]), pos)
            if pos < 0 or pos + 9 + _CHUNK_FIXED.size > size:
                return None
            if pos not in done and self._is_chunk(mm, pos, size):
                return pos
            pos += 1

    @staticmethod
    def _is_chunk(mm: mmap.mmap, pos: int, size: int) -> bool:
        _, length = _HEAD.unpack_from(mm, pos)
        if pos + 9 + length > size or length < _CHUNK_FIXED.size + 8:
            return False
        _, _, usize, crc, clen = _CHUNK_FIXED.unpack_from(mm, pos + 9)
        if clen > 8 or crc == 0 or usize > _MAX_CHUNK_BYTES:
            return False
        comp = bytes(mm[pos + 9 + _CHUNK_FIXED.size : pos + 9 + _CHUNK_FIXED.size + clen])
        if comp.decode("ascii", "replace") not in _COMPRESSIONS:
            return False
        if length != _CHUNK_FIXED.size + clen + 8 + _data_len(mm, pos, clen):
            return False
        try:
            _frame_chunk(_chunk_data(mm, pos, length)[0])
        except _Bad:
            return False
        return True


def read_chunk(path: str | Path, chunk: int) -> bytes | memoryview:
    """The decompressed records of the chunk at file offset `chunk` (one read, no scan).
    Raises OSError when the file cannot be read, ValueError when no chunk is there."""
    with open(path, "rb") as f:
        f.seek(chunk)
        head = f.read(9)
        if len(head) < 9:
            raise ValueError(f"no chunk at offset {chunk}: the file ends there")
        opcode, length = _HEAD.unpack(head)
        if opcode != Opcode.CHUNK:
            raise ValueError(f"no chunk at offset {chunk} (opcode {opcode:#04x})")
        body = f.read(length)
    if len(body) != length:
        raise ValueError(f"the chunk at offset {chunk} is cut off")
    try:
        # as before: the scan that found the message checked the CRC
        return _chunk_data(head + body, 0, length, check_crc=False)[0]
    except _Bad as e:
        raise ValueError(f"the chunk at offset {chunk} is damaged: {e}") from None


def read_message_data(path: str | Path, pos: MessagePos) -> bytes:
    """One message's data by its position, reading only its chunk."""
    if pos.chunk < 0:
        with open(path, "rb") as f:
            f.seek(pos.offset)
            return f.read(pos.length)
    return bytes(read_chunk(path, pos.chunk)[pos.offset : pos.offset + pos.length])


# Pages of the map behind the read position are released once this many bytes have
# gone by outside chunks (a chunk's own pages are released as soon as it is
# decompressed): records outside chunks are small, so this bounds what a pass holds.
_RELEASE_BYTES = 1 << 20
_PAGE = mmap.PAGESIZE


def _release(mm: mmap.mmap, start: int, end: int) -> int:
    """Drop the pages of [start, end) from this process's map once read: file pages a
    map has touched count in its resident set until unmapped, so a linear pass over a
    7 GB session would otherwise end holding 7 GB "resident" (they stay in the page
    cache; a later touch reads them back). Returns where the next release starts."""
    a, b = start // _PAGE * _PAGE, end // _PAGE * _PAGE
    if b > a and hasattr(mm, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        try:
            mm.madvise(mmap.MADV_DONTNEED, a, b - a)
        except OSError:
            return start
        return b
    return start


def _tail_offsets(mm: mmap.mmap, size: int) -> list[int]:
    """Where to resume reading in a file that ends with a footer and the magic: its
    DataEnd record, its summary, its footer (those that look like records)."""
    foot = size - len(MAGIC) - 9 - _FOOTER_LEN
    if foot < len(MAGIC) or mm[size - len(MAGIC) :] != MAGIC:
        return []
    opcode, length = _HEAD.unpack_from(mm, foot)
    if opcode != Opcode.FOOTER or length != _FOOTER_LEN:
        return []
    (summary_start,) = struct.unpack_from("<Q", mm, foot + 9)
    data_end = (summary_start or foot) - 13
    out = []
    for off in (data_end, summary_start, foot):
        if len(MAGIC) <= off <= foot and off + 9 <= size:
            op, n = _HEAD.unpack_from(mm, off)
            if op in _KNOWN_OPCODES and off + 9 + n <= size:
                out.append(off)
    return sorted(set(out))


def _data_len(mm: mmap.mmap, pos: int, clen: int) -> int:
    off = pos + 9 + _CHUNK_FIXED.size + clen
    if off + 8 > len(mm):
        return -1
    (n,) = struct.unpack_from("<Q", mm, off)
    return int(n)


__all__ = [
    "MAGIC",
    "Damage",
    "MessagePos",
    "ScanReport",
    "Scanner",
    "read_chunk",
    "read_message_data",
]
