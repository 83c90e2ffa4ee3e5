"""Row-parallel pixel work for the renderer: the caller's thread takes the top half
of a row range and one helper thread the bottom half. NumPy's array loops and
OpenCV release the GIL, so both cores work; every pixel is still computed by the
same operations, so the bytes do not depend on the split."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

RowFn = Callable[[int, int], None]
T = TypeVar("T")


class RowSplit:
    def __init__(self, min_rows: int = 48) -> None:
        self.min_rows = min_rows
        self._pool: ThreadPoolExecutor | None = None

    def _helper(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="rig-render")
        return self._pool

    def submit(self, fn: Callable[[], T]) -> Future[T]:
        """fn() on the helper thread, while the caller does something else."""
        return self._helper().submit(fn)

    def run(self, rows: int, fn: RowFn) -> None:
        """fn(r0, r1) over [0, rows), in two halves at once when there is enough work."""
        if rows < self.min_rows:
            fn(0, rows)
            return
        mid = rows // 2
        fut = self._helper().submit(fn, mid, rows)
        try:
            fn(0, mid)
        finally:
            fut.result()  # never return (or raise) while the helper still writes

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
