"""Jobs sent to a process pool a few at a time, each still with a future of its own.

A process pool's own cost per task, in the main process (its work queue, the wake-ups
of its two threads, the pipe), is about half a millisecond: measured against a pair's
~20 ms of work on 2 cores, a tenth of what the main process does. One task carrying
BATCH calls costs about as much as one carrying one call.

`Batching` gathers calls and submits them together as one task of the pool it wraps
when BATCH are gathered, or when `flush()` is called: a caller must flush before
waiting on any future it got (the pipeline does, before it blocks), or it waits for
calls that were never sent.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor, Future
from functools import partial
from typing import Any

BATCH = 4  # calls per task: 3 tasks in flight on 2 workers keep both busy (pipeline's window)


def run_calls(calls: list[tuple[Callable[..., Any], tuple[Any, ...]]]) -> list[tuple[bool, Any]]:
    """Each call's (True, result) or (False, the exception it raised), in order: one
    call's failure is its own, not its batch's."""
    out: list[tuple[bool, Any]] = []
    for fn, args in calls:
        try:
            out.append((True, fn(*args)))
        except Exception as e:
            out.append((False, e))
    return out


def _settle(futs: list[Future[Any]], batch: Future[list[tuple[bool, Any]]]) -> None:
    if batch.cancelled():
        for f in futs:
            f.cancel()
        return
    exc = batch.exception()
    if exc is not None:  # the task itself failed (a worker died): every call with it
        for f in futs:
            f.set_exception(exc)
        return
    for f, (ok, value) in zip(futs, batch.result(), strict=True):
        if ok:
            f.set_result(value)
        else:
            f.set_exception(value)


class Batching(Executor):
    """`inner`'s tasks made of up to `size` calls each (see the module's docstring)."""

    def __init__(self, inner: Executor, size: int = BATCH) -> None:
        if size < 1:
            raise ValueError(f"batch size {size} is not positive")
        self.inner = inner
        self.size = size
        self._calls: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
        self._futs: list[Future[Any]] = []

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        f: Future[Any] = Future()
        self._calls.append((partial(fn, **kwargs) if kwargs else fn, args))
        self._futs.append(f)
        if len(self._calls) >= self.size:
            self.flush()
        return f

    def flush(self) -> None:
        """Send the calls gathered so far."""
        if not self._calls:
            return
        calls, futs = self._calls, self._futs
        self._calls, self._futs = [], []
        try:
            batch = self.inner.submit(run_calls, calls)
        except BaseException as e:  # the pool is shut or broken: the calls fail with it
            for f in futs:
                f.set_exception(e)
            raise
        batch.add_done_callback(partial(_settle, futs))

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Flushes (or, cancelling, drops) what is gathered; the pool it wraps is its
        owner's to shut."""
        if cancel_futures:
            for f in self._futs:
                f.cancel()
            self._calls, self._futs = [], []
        else:
            self.flush()
