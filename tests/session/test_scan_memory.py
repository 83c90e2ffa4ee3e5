"""What a pass over a session holds: the scan keeps no chunk's messages beyond the one
being read, and gives a chunk's pages of the map back as soon as it is decompressed
(so that the memory of a pass does not depend on the session's length)."""

from __future__ import annotations

import gc
import weakref
from pathlib import Path

import pytest
from mcap.records import Message

from rig.session import scan
from rig.session.scan import Scanner

from .conftest import chunk_oracle, write_session


@pytest.fixture
def session(tmp_path: Path) -> Path:
    return write_session(tmp_path / "s.mcap", n=200, chunk_size=2000)


def test_a_yielded_message_is_not_held_by_the_scan(session):
    """Once the reader lets go of a message, nothing in the scan keeps it alive, even
    while the rest of its chunk is being read."""
    it = Scanner(session).records()
    alive = 0
    checked = 0
    prev: weakref.ref[Message] | None = None
    for rec in it:
        if prev is not None:
            gc.collect()
            alive += prev() is not None
            checked += 1
        prev = weakref.ref(rec) if isinstance(rec, Message) else None
        del rec
    assert checked > 100
    assert alive == 0


def test_each_chunk_is_released_from_the_map_before_its_messages_are_read(session, monkeypatch):
    """The pages of a chunk are handed back once it is decompressed: when its first
    message is yielded, the map has been released up to the chunk's end."""
    released: list[int] = []
    real = scan._release

    def spy(mm, start, end):  # type: ignore[no-untyped-def]
        out = real(mm, start, end)
        released.append(end)
        return out

    monkeypatch.setattr(scan, "_release", spy)
    chunks = chunk_oracle(session)
    assert len(chunks) > 5
    sc = Scanner(session)
    seen_chunks = set()
    for rec in sc.records():
        if isinstance(rec, Message) and sc.position is not None:
            c = sc.position.chunk
            if c in seen_chunks:
                continue
            seen_chunks.add(c)
            end = next(ch.end for ch in chunks if ch.start == c)
            assert released and released[-1] >= end
    assert len(seen_chunks) == len(chunks)


def test_the_scan_still_yields_every_message_of_every_chunk(session):
    """Messages copied out one by one are the messages mcap itself reads, in order."""
    chunks = chunk_oracle(session)
    got = [
        (r.channel_id, r.log_time, bytes(r.data))
        for r in Scanner(session).records()
        if isinstance(r, Message)
    ]
    assert set(got) == set().union(*(c.messages for c in chunks))
    assert len(got) == sum(len(c.messages) for c in chunks)
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
