"""The recorder writes everything in the order it was given, whether woken by an
image or not, keeps its queue bounded, and reports a failed write."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.session.recorder import Recorder, RecorderError


class _Writer:
    def __init__(self, delay_s: float = 0.0, fail_at: int | None = None) -> None:
        self.path = Path("fake.mcap")
        self.log: list[tuple[str, Any]] = []
        self.delay_s = delay_s
        self.fail_at = fail_at
        self.closed = False
        self.seen = threading.Event()

    def _record(self, what: tuple[str, Any]) -> None:
        if self.fail_at is not None and len(self.log) == self.fail_at:
            raise OSError("disk full")
        time.sleep(self.delay_s)
        self.log.append(what)
        self.seen.set()

    def write(self, topic: str, t: float, data: dict[str, Any]) -> None:
        self._record((topic, data["i"]))

    def write_image(self, t: float, seq: int, jpeg: bytes) -> None:
        assert jpeg[:2] == b"\xff\xd8"
        self._record(("image", seq))

    def close(self) -> None:
        self.closed = True


def _img() -> np.ndarray:
    return np.zeros((8, 8, 3), np.uint8)


def test_order_is_kept_across_messages_and_images() -> None:
    w = _Writer()
    rec = Recorder(w)  # type: ignore[arg-type]
    expected: list[tuple[str, Any]] = []
    for seq in range(20):
        for k in range(3):
            rec.message("/m", 0.0, {"i": 3 * seq + k})
            expected.append(("/m", 3 * seq + k))
        rec.image(seq, 0.0, _img())
        expected.append(("image", seq))
    rec.close()
    assert w.log == expected and w.closed
    assert rec.images == 20


def test_a_message_without_an_image_is_written_soon() -> None:
    w = _Writer()
    rec = Recorder(w, linger_s=0.02)  # type: ignore[arg-type]
    try:
        rec.message("/m", 0.0, {"i": 1})
        assert w.seen.wait(2.0)
        assert w.log == [("/m", 1)]
    finally:
        rec.close()


def test_the_queue_is_bounded() -> None:
    w = _Writer(delay_s=0.01)
    rec = Recorder(w, depth=4)  # type: ignore[arg-type]
    most = 0
    for i in range(40):
        rec.message("/m", 0.0, {"i": i})
        most = max(most, len(rec._items))
    rec.close()
    assert most <= 4
    assert [i for _, i in w.log] == list(range(40))


def test_a_failed_write_is_reported_and_the_file_still_closed() -> None:
    w = _Writer(fail_at=2)
    rec = Recorder(w)  # type: ignore[arg-type]
    for i in range(5):
        rec.message("/m", 0.0, {"i": i})
    with pytest.raises(RecorderError, match="disk full"):
        rec.close()
    assert w.closed and len(w.log) == 2
