"""Calls batched into a pool's tasks (rig.annotate.batching) each get their own result or
their own exception, in a process pool as inline, and nothing is sent before a batch is
full or flushed."""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any

import pytest

from rig.annotate.batching import Batching


def _square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


class _Counting(ThreadPoolExecutor):
    def __init__(self) -> None:
        super().__init__(max_workers=1)
        self.tasks = 0

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> Future[Any]:
        self.tasks += 1
        return super().submit(fn, *args, **kwargs)


def test_each_call_has_its_own_result_and_exception_in_a_process_pool():
    with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
        b = Batching(pool, 3)
        futs = [b.submit(_square, x) for x in (1, 2, -3, 4, 5, -6, 7)]
        b.flush()
        for x, f in zip((1, 2, -3, 4, 5, -6, 7), futs, strict=True):
            if x < 0:
                with pytest.raises(ValueError, match=f"negative: {x}"):
                    f.result(timeout=30)
            else:
                assert f.result(timeout=30) == x * x


def test_a_batch_is_sent_when_full_or_flushed_and_not_before():
    with _Counting() as pool:
        b = Batching(pool, 4)
        futs = [b.submit(_square, x) for x in range(6)]
        assert pool.tasks == 1  # the first four
        assert not futs[4].done() and not futs[5].done()
        b.flush()
        assert pool.tasks == 2
        assert [f.result(timeout=10) for f in futs] == [x * x for x in range(6)]
        b.flush()  # nothing gathered: nothing sent
        assert pool.tasks == 2


def test_a_failed_task_fails_every_call_in_it_and_cancelling_drops_the_rest():
    pool = ThreadPoolExecutor(1)
    pool.shutdown()
    b = Batching(pool, 2)
    f1 = b.submit(_square, 1)
    with pytest.raises(RuntimeError):
        b.submit(_square, 2)  # the batch goes to a shut pool
    assert isinstance(f1.exception(timeout=1), RuntimeError)
    with _Counting() as live:
        c = Batching(live, 5)
        g = c.submit(_square, 3)
        c.shutdown(cancel_futures=True)
        assert g.cancelled() and live.tasks == 0


def test_a_batch_size_under_one_is_refused():
    with pytest.raises(ValueError, match="not positive"):
        Batching(ThreadPoolExecutor(1), 0)
