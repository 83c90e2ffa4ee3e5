"""RowSplit hands every row to exactly one call, whichever thread runs it, and never
returns while a band is still being written."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rig.sim.parallel import RowSplit


@pytest.mark.parametrize("rows", [1, 47, 95, 96, 97, 720, 1081])
def test_every_row_once(rows: int) -> None:
    split = RowSplit(min_rows=48, bands=4)
    hits = np.zeros(rows, np.int32)
    threads: set[str] = set()

    def fn(r0: int, r1: int) -> None:
        threads.add(threading.current_thread().name)
        time.sleep(0.002)
        hits[r0:r1] += 1

    try:
        split.run(rows, fn)
    finally:
        split.close()
    assert (hits == 1).all()
    if rows >= 96:
        assert threads  # split into bands; one or both threads took them


def test_returns_only_when_the_helper_is_done() -> None:
    split = RowSplit(min_rows=8, bands=2)
    done: list[int] = []

    def fn(r0: int, r1: int) -> None:
        if r0 > 0:
            time.sleep(0.05)
        done.append(r0)

    try:
        for _ in range(5):
            done.clear()
            split.run(64, fn)
            assert sorted(done) == [0, 32]
    finally:
        split.close()


def test_an_error_in_a_band_is_raised() -> None:
    split = RowSplit(min_rows=8, bands=4)

    def fn(r0: int, r1: int) -> None:
        if r0 >= 32:
            raise ValueError(f"band {r0}")

    try:
        with pytest.raises(ValueError, match="band"):
            split.run(64, fn)
    finally:
        split.close()


def test_result_or_run_computes_what_the_busy_helper_has_not_begun() -> None:
    split = RowSplit()
    gate = threading.Event()
    try:
        busy = split.submit(gate.wait)  # the helper's one thread is taken
        fut = split.submit(lambda: threading.current_thread().name)
        here = threading.current_thread().name
        assert split.result_or_run(fut, lambda: here) == here
        gate.set()
        assert busy.result() is True
        started = split.submit(lambda: "helper")
        time.sleep(0.05)
        assert split.result_or_run(started, lambda: "here") == "helper"
    finally:
        gate.set()
        split.close()
