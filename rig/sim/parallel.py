"""Row-parallel pixel work for the renderer: the caller's thread and one helper thread
share a row range, band by band. NumPy's array loops and OpenCV release the GIL, so
both cores work; every pixel is still computed by the same operations, so the bytes
do not depend on the split.

The bands are taken from a shared counter rather than halved in advance: on a machine
where the two cores are also wanted by the recorder's JPEG encoding (or by anything
else), the thread that has a core does the work instead of waiting for the one that
has none. A helper job that has not started by the time the caller ran out of bands
is cancelled, not waited for."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

RowFn = Callable[[int, int], None]
T = TypeVar("T")


class _Bands:
    """[0, rows) in `n` bands, handed out once each to whichever thread asks."""

    def __init__(self, rows: int, n: int) -> None:
        self.edges = [rows * i // n for i in range(n + 1)]
        self._next = 0
        self._lock = threading.Lock()

    def take(self) -> tuple[int, int] | None:
        with self._lock:
            i = self._next
            if i >= len(self.edges) - 1:
                return None
            self._next = i + 1
        return self.edges[i], self.edges[i + 1]

    def drain(self, fn: RowFn) -> None:
        while (band := self.take()) is not None:
            fn(*band)


class RowSplit:
    def __init__(self, min_rows: int = 48, bands: int = 4) -> None:
        self.min_rows = min_rows
        self.bands = bands
        self._pool: ThreadPoolExecutor | None = None

    def _helper(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="rig-render")
        return self._pool

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        """fn() on the helper thread, while the caller does something else; see
        result_or_run for collecting it."""
        return self._helper().submit(fn)

    @staticmethod
    def result_or_run(fut: Future[T], fn: Callable[[], T]) -> T:
        """The result of a submitted fn: computed here when the helper has not begun it
        (it is busy or has no core), else awaited."""
        if fut.cancel():
            return fn()
        return fut.result()

    def run(self, rows: int, fn: RowFn) -> None:
        """fn(r0, r1) over [0, rows) in bands, on this thread and the helper at once
        when there is enough work."""
        if rows < 2 * self.min_rows:
            fn(0, rows)
            return
        bands = _Bands(rows, max(2, min(self.bands, rows // self.min_rows)))
        fut = self._helper().submit(bands.drain, fn)
        try:
            bands.drain(fn)
        finally:
            if not fut.cancel():
                fut.result()  # never return (or raise) while the helper still writes

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
