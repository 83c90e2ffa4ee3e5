"""How the image payloads reach worker processes (rig.annotate.dispatch.PayloadRing):
forked workers read them from an anonymous shared map made before they forked; workers
started otherwise, or forked before the ring was made, from a named segment."""

from __future__ import annotations

import pytest

from rig.annotate import fetch
from rig.annotate.dispatch import PayloadRing, make_executor, make_payloads
from rig.annotate.source import Frame


def _frames() -> tuple[Frame, Frame]:
    uv = Frame(1, 0.0, None, b"QUJD" * 3000 + b"uv", "jpeg", None)
    white = Frame(2, 0.03, None, b"WFla" * 2000 + b"white", "jpeg", None)
    return uv, white


def _round_trip(ex, ring: PayloadRing) -> None:
    uv, white = _frames()
    for _ in range(3):  # the slot released and taken again
        how, slot = ring.pair("s", uv, white)
        assert how is not None and slot is not None
        assert ex.submit(how).result(timeout=120) == (uv.image_b64, white.image_b64)
        ring.release(slot)


def test_forked_workers_read_the_map_they_inherited():
    ex = make_executor("process", 2)
    ring = make_payloads(ex, 2)
    try:
        assert isinstance(ring, PayloadRing) and ring.map is not None and ring.seg is None
        how, slot = ring.pair("s", *_frames())
        assert isinstance(how, fetch.InheritedImages)
        ring.release(slot)
        _round_trip(ex, ring)
    finally:
        ex.shutdown()
        ring.close()


@pytest.mark.parametrize("start", ["late", "spawn"])
def test_other_workers_read_a_named_segment(start, monkeypatch):
    if start == "spawn":
        monkeypatch.setenv("RIG_ANNOTATE_START", "spawn")
    ex = make_executor("process", 1)
    if start == "late":  # forked before the ring exists: it cannot inherit the map
        assert ex.submit(int, "7").result(timeout=120) == 7
    ring = make_payloads(ex, 1)
    try:
        assert isinstance(ring, PayloadRing) and ring.map is None and ring.seg is not None
        how, slot = ring.pair("s", *_frames())
        assert isinstance(how, fetch.SharedImages)
        ring.release(slot)
        _round_trip(ex, ring)
    finally:
        ex.shutdown()
        ring.close()
