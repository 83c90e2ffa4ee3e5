"""Session reader that survives truncation.

It reads linearly (never the summary), so a session cut off by a crash yields
every message up to the damaged chunk and reports that it was truncated.
"""

from __future__ import annotations

import base64
import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from rig.session import channels


class SessionError(RuntimeError):
    pass


@dataclass
class Record:
    topic: str
    log_time_ns: int
    data: dict[str, Any]

    @property
    def t(self) -> float:
        return self.log_time_ns / 1e9


@dataclass
class ReadResult:
    truncated: bool = False
    problem: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


class SessionReader:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise SessionError(f"{self.path}: no such session file")
        with self.path.open("rb") as f:
            magic = f.read(8)
        if magic != b"\x89MCAP0\r\n":
            raise SessionError(f"{self.path}: not an MCAP file (bad magic {magic[:8]!r})")
        self.status = ReadResult()
        self._metadata: dict[str, dict[str, str]] | None = None

    def records(
        self, topics: Iterable[str] | None = None, *, raw_image_data: bool = False
    ) -> Iterator[Record]:
        """All messages of `topics` in file order (which is log-time order for rig's writer).
        raw_image_data: leave each image's base64 payload as bytes, uncopied by the JSON
        parser, for a worker to decode (what annotation does)."""
        wanted = set(topics) if topics is not None else None
        chans: dict[int, str] = {}
        meta: dict[str, dict[str, str]] = {}
        try:
            with self.path.open("rb") as f:
                for rec in StreamReader(f, skip_magic=False).records:
                    if isinstance(rec, Channel):
                        chans[rec.id] = rec.topic
                    elif isinstance(rec, Message):
                        topic = chans.get(rec.channel_id)
                        if topic is None or (wanted is not None and topic not in wanted):
                            continue
                        try:
                            data = (
                                _split_image(rec.data)
                                if raw_image_data and topic == channels.IMAGE
                                else json.loads(rec.data)
                            )
                        except ValueError as e:
                            raise SessionError(
                                f"{self.path}: message on {topic} at {rec.log_time} ns "
                                f"is not JSON: {e}"
                            ) from None
                        yield Record(topic, rec.log_time, data)
                    elif isinstance(rec, Metadata):
                        meta[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Schema):
                        pass
        except SessionError:
            raise
        except (McapError, EOFError, ValueError, OSError, struct.error) as e:
            # A linear read of a crashed file ends here; what came before is kept.
            self.status.truncated = True
            self.status.problem = f"{type(e).__name__}: {e}"
        finally:
            if self._metadata is None or meta:
                self._metadata = meta
            self.status.metadata = self._metadata or {}

    def metadata(self, *, until: Iterable[str] = ()) -> dict[str, dict[str, str]]:
        """Metadata records. Reads the file once if nothing has been read yet; with
        `until`, stops at the first message if those records came before it (rig's
        writer puts them first), so a large session need not be read twice."""
        if self._metadata is not None:
            return self._metadata
        needed = set(until)
        if needed:
            early: dict[str, dict[str, str]] = {}
            try:
                with self.path.open("rb") as f:
                    for rec in StreamReader(f, skip_magic=False).records:
                        if isinstance(rec, Metadata):
                            early[rec.name] = dict(rec.metadata)
                        elif isinstance(rec, Message):
                            break
            except Exception:  # damaged early: the full pass below reports it
                early = {}
            if needed <= set(early):
                return early
        for _ in self.records(topics=()):
            pass
        return self._metadata or {}

    def topics_present(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for r in self.records():
            counts[r.topic] = counts.get(r.topic, 0) + 1
        return counts


_DATA_KEY = b'"data":"'


def _split_image(raw: bytes) -> dict[str, Any]:
    """Parse a CompressedImage message without passing its base64 payload through the
    JSON parser: the payload (base64 has no quotes) is cut out and kept as bytes."""
    i = raw.find(_DATA_KEY)
    if i >= 0:
        a = i + len(_DATA_KEY)
        b = raw.find(b'"', a)
        if b > 0:
            d: dict[str, Any] = json.loads(raw[:a] + raw[b:])
            d["data"] = raw[a:b]
            return d
    out: dict[str, Any] = json.loads(raw)
    return out


def decode_image_message(data: dict[str, Any]) -> bytes:
    """JPEG/PNG bytes of a foxglove.CompressedImage message."""
    return base64.b64decode(data["data"])


__all__ = [
    "Record",
    "SessionError",
    "SessionReader",
    "channels",
    "decode_image_message",
]
