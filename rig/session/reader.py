"""Session reader that survives truncation and damage.

It reads linearly (rig.session.scan, never trusting the summary), so a session
cut off by a crash yields every message before the cut, and a session with a
damaged chunk yields every record of every other chunk; `status` says what was
cut off or damaged, by file offset.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata

from rig.session import channels
from rig.session.scan import MAGIC, Damage, MessagePos, Scanner


class SessionError(RuntimeError):
    pass


@dataclass
class Record:
    topic: str
    log_time_ns: int
    data: dict[str, Any]
    pos: MessagePos | None = None  # where the message lies in the file (scan.read_message_data)

    @property
    def t(self) -> float:
        return self.log_time_ns / 1e9


@dataclass
class ReadResult:
    truncated: bool = False  # the file ends before its footer (a crash, a copy cut short)
    problem: str = ""  # one line for a person; empty when the file is whole
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    damaged: list[Damage] = field(default_factory=list)  # spans skipped, by file offset
    orphan_messages: int = 0  # messages skipped because their channel was in a damaged chunk

    @property
    def complete(self) -> bool:
        return not self.truncated and not self.damaged and not self.orphan_messages


class SessionReader:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise SessionError(f"{self.path}: no such session file")
        if self.path.is_dir():
            raise SessionError(f"{self.path}: is a folder, not a session file")
        try:
            with self.path.open("rb") as f:
                magic = f.read(8)
        except OSError as e:
            raise SessionError(f"{self.path}: cannot read: {e.strerror or e}") from None
        if magic != MAGIC:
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
        summary: dict[int, str] | None = None
        meta: dict[str, dict[str, str]] = {}
        orphans = 0
        scanner = Scanner(self.path)
        finished = False
        try:
            for rec in scanner.records():
                if isinstance(rec, Channel):
                    chans.setdefault(rec.id, rec.topic)
                elif isinstance(rec, Message):
                    topic = chans.get(rec.channel_id)
                    if topic is None:
                        if summary is None:
                            summary = {i: c.topic for i, c in scanner.summary_channels()[1].items()}
                        topic = summary.get(rec.channel_id)
                        if topic is None:
                            orphans += 1
                            continue
                    if wanted is not None and topic not in wanted:
                        continue
                    try:
                        data = (
                            _split_image(rec.data)
                            if raw_image_data and topic == channels.IMAGE
                            else json.loads(rec.data)
                        )
                    except ValueError as e:
                        raise SessionError(
                            f"{self.path}: message on {topic} at {rec.log_time} ns is not JSON: {e}"
                        ) from None
                    yield Record(topic, rec.log_time, data, scanner.position)
                elif isinstance(rec, Metadata):
                    meta[rec.name] = dict(rec.metadata)
            finished = True
        except OSError as e:
            raise SessionError(f"{self.path}: cannot read: {e.strerror or e}") from None
        finally:
            if finished:
                self._set_status(scanner, orphans)
            if self._metadata is None or meta:
                self._metadata = meta
            self.status.metadata = self._metadata or {}

    def _set_status(self, scanner: Scanner, orphans: int) -> None:
        rep = scanner.report
        st = self.status
        st.truncated = not rep.complete
        st.damaged = list(rep.damage)
        st.orphan_messages = orphans
        parts = []
        if rep.damage:
            n = len(rep.damage)
            parts.append(
                f"{n} damaged span{'s' if n > 1 else ''} skipped: "
                + "; ".join(str(d) for d in rep.damage[:5])
                + ("; ..." if n > 5 else "")
            )
        if orphans:
            parts.append(
                f"{orphans} messages skipped: their channel was defined in a damaged chunk"
            )
        if rep.cut_off:
            parts.append(rep.cut_off)
        st.problem = "; ".join(parts)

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
                for rec in Scanner(self.path).records():
                    if isinstance(rec, Metadata):
                        early[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Message):
                        break
            except OSError:  # the full pass below reports it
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
    "Damage",
    "ReadResult",
    "Record",
    "SessionError",
    "SessionReader",
    "channels",
    "decode_image_message",
]
