"""The reader against files damaged byte by byte: it never raises, never yields a
message that was not written, names every damaged chunk by its offset, and
recovers every message of every chunk the damage did not touch (locality)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from rig.session.reader import SessionReader

from .conftest import chunk_oracle, write_session


def _messages(path: Path) -> tuple[set[tuple[str, int, str]], SessionReader]:
    r = SessionReader(path)
    got = {(m.topic, m.log_time_ns, json.dumps(m.data, sort_keys=True)) for m in r.records()}
    return got, r


def _by_chunk(path: Path) -> list[tuple[int, int, set[tuple[str, int, str]]]]:
    """(start, end, messages) of each chunk, from mcap's own reader."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        ids = {i: c.topic for i, c in summary.channels.items()}
    out = []
    for c in chunk_oracle(path):
        msgs = {(ids[ch], t, json.dumps(json.loads(d), sort_keys=True)) for ch, t, d in c.messages}
        out.append((c.start, c.end, msgs))
    return out


def test_an_intact_session_is_complete(small_session):
    got, r = _messages(small_session)
    assert len(got) == 80
    assert r.status.complete and not r.status.truncated and not r.status.damaged
    assert r.status.problem == ""


def test_a_corrupted_chunk_is_named_by_offset_and_the_others_survive(small_session, tmp_path):
    chunks = _by_chunk(small_session)
    start, end, lost = chunks[5]
    data = bytearray(small_session.read_bytes())
    data[(start + end) // 2] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    got, r = _messages(bad)
    everything = set().union(*(m for _, _, m in chunks))
    assert got == everything - lost
    assert not r.status.truncated  # the footer is still there
    assert not r.status.complete
    assert [(d.offset, d.what) for d in r.status.damaged] == [(start, "chunk")]
    assert f"offset {start}" in r.status.problem


def test_a_cut_off_session_keeps_every_whole_chunk(small_session, tmp_path):
    chunks = _by_chunk(small_session)
    start, _, _ = chunks[7]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(small_session.read_bytes()[: start + 20])
    got, r = _messages(cut)
    assert got == set().union(*(m for _, _, m in chunks[:7]))
    assert r.status.truncated and not r.status.damaged
    assert f"offset {start}" in r.status.problem


def test_every_single_byte_flip(tmp_path):
    """Flip each byte in turn (after the magic). Property, not a threshold: the
    reader yields a subset of what was written, everything of every chunk that does
    not hold the flipped byte, and reports damage whenever something is missing."""
    src = write_session(tmp_path / "s.mcap", n=30, chunk_size=300)
    chunks = _by_chunk(src)
    everything = set().union(*(m for _, _, m in chunks))
    original = src.read_bytes()
    bad = tmp_path / "bad.mcap"
    checked = 0
    for off in range(8, len(original)):
        data = bytearray(original)
        data[off] ^= 0xFF
        bad.write_bytes(bytes(data))
        got, r = _messages(bad)
        assert got <= everything, off
        for start, end, msgs in chunks:
            if not start <= off < end:
                assert msgs <= got, (off, start)
        if got != everything:
            assert r.status.damaged or r.status.orphan_messages, off
            assert not r.status.complete
            hit = [d for d in r.status.damaged if d.offset <= off < d.offset + d.length]
            assert hit, (off, r.status.damaged)
        checked += 1
    assert checked == len(original) - 8


@pytest.mark.parametrize("n_bytes", [1, 9, 100])
def test_garbage_appended_after_a_crash_is_reported(small_session, tmp_path, n_bytes):
    chunks = _by_chunk(small_session)
    start = chunks[-1][1]
    data = small_session.read_bytes()[:start] + b"\xee" * n_bytes
    p = tmp_path / "g.mcap"
    p.write_bytes(data)
    got, r = _messages(p)
    assert got == set().union(*(m for _, _, m in chunks))
    assert r.status.truncated
