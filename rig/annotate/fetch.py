"""How a worker gets the images of its job: a small picklable callable the job carries.

On one machine the parent already holds every image (it reads the session once, in
order) and hands the payloads over in shared memory: a map its forked workers
inherited (`InheritedImages`), or a named segment for workers started otherwise
(`SharedImages`). Workers on
other machines cannot see that memory: they get where the image messages lie in
the session file (`SessionImages`: path, chunk offset, offset and length in the
chunk) and read them themselves, which needs the session at the same path on
every machine (a shared filesystem). Either way the worker ends up with the very
base64 bytes the session stores, so the detection is the same.
"""

from __future__ import annotations

import os
import socket
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rig.session.reader import _split_image
from rig.session.scan import MessagePos, read_chunk

Payload = bytes | str


class ImageFetch(Protocol):
    """Returns the job's image payloads (base64 as stored), in the order it was made with."""

    def __call__(self) -> tuple[Payload, ...]: ...


class ImageFetchError(RuntimeError):
    """A worker could not read the images of its job; the message says where and why."""


# --- shared memory (one machine) ------------------------------------------------------------

_SEGMENTS: dict[str, Any] = {}  # per worker process: segments attached so far


def shm_bytes(name: str, offset: int, length: int) -> bytes:
    """A payload the parent placed in shared memory (attached once per worker)."""
    from multiprocessing import shared_memory

    seg = _SEGMENTS.get(name)
    if seg is None:
        seg = shared_memory.SharedMemory(name=name)
        import multiprocessing as mp

        if mp.get_start_method(allow_none=True) != "fork":
            # a spawned worker has its own resource tracker, which would unlink the
            # parent's segment when the worker exits (bpo-38119); a forked one shares the
            # parent's, which must keep its single registration
            try:
                from multiprocessing import resource_tracker

                resource_tracker.unregister(seg._name, "shared_memory")  # type: ignore[attr-defined]
            except Exception:
                pass
        _SEGMENTS[name] = seg
    return bytes(seg.buf[offset : offset + length])  # type: ignore[index]


_INHERITED: dict[int, Any] = {}  # anonymous shared maps made before the workers forked


def inherit_map(key: int, buf: Any) -> None:
    """Make `buf` (an anonymous MAP_SHARED mmap) what `InheritedImages(key, ...)` reads:
    set in the main process before the pool forks, the workers see the same pages."""
    _INHERITED[key] = buf


def forget_map(key: int) -> None:
    _INHERITED.pop(key, None)


@dataclass(frozen=True)
class InheritedImages:
    """Payloads laid end to end from `offset` in a map the worker inherited by fork
    (no name in /dev/shm, so no resource tracker process and nothing to leak)."""

    key: int
    offset: int
    lengths: tuple[int, ...]

    def __call__(self) -> tuple[Payload, ...]:
        buf, out, at = _INHERITED[self.key], [], self.offset
        for n in self.lengths:
            out.append(bytes(buf[at : at + n]))
            at += n
        return tuple(out)


@dataclass(frozen=True)
class SharedImages:
    """Payloads laid end to end in a shared-memory segment from `offset`."""

    segment: str
    offset: int
    lengths: tuple[int, ...]

    def __call__(self) -> tuple[Payload, ...]:
        out, at = [], self.offset
        for n in self.lengths:
            out.append(shm_bytes(self.segment, at, n))
            at += n
        return tuple(out)


# --- the session file (any machine that sees it) --------------------------------------------


class ChunkCache:
    """The last few decompressed chunks a worker read: a 4 MB chunk holds a dozen or
    more images and consecutive pairs mostly share one, so it is decompressed about
    once per worker rather than once per pair. Keyed by the file's size and mtime too,
    so a session rewritten under the same name is never served stale."""

    def __init__(self, keep: int = 3) -> None:
        self.keep = keep
        self._lock = threading.Lock()  # a Dask worker runs several tasks in threads
        self._chunks: OrderedDict[tuple[str, int, int, int], bytes | memoryview] = OrderedDict()

    def get(self, path: str, chunk: int) -> bytes | memoryview:
        st = os.stat(path)
        key = (path, st.st_size, st.st_mtime_ns, chunk)
        with self._lock:
            data = self._chunks.get(key)
            if data is not None:
                self._chunks.move_to_end(key)
                return data
        data = read_chunk(path, chunk)
        with self._lock:
            self._chunks[key] = data
            while len(self._chunks) > self.keep:
                self._chunks.popitem(last=False)
        return data


_CHUNKS = ChunkCache()  # per worker process


def message_bytes(path: str, pos: MessagePos, cache: ChunkCache = _CHUNKS) -> bytes:
    if pos.chunk < 0:
        with open(path, "rb") as f:
            f.seek(pos.offset)
            return f.read(pos.length)
    return bytes(cache.get(path, pos.chunk)[pos.offset : pos.offset + pos.length])


@dataclass(frozen=True)
class SessionImages:
    """Image messages read from the session file where they lie."""

    path: str  # absolute, as the workers see it
    positions: tuple[MessagePos, ...]

    def __call__(self) -> tuple[Payload, ...]:
        try:
            out: list[Payload] = []
            for p in self.positions:
                raw = message_bytes(self.path, p)
                if len(raw) != p.length:
                    raise ValueError(f"the file ends before offset {p.offset + p.length}")
                out.append(_split_image(raw)["data"])
            return tuple(out)
        except OSError as e:
            raise ImageFetchError(
                f"{self.path}: a worker on {socket.gethostname()} cannot read the session "
                f"({e.strerror or e}); every worker must see the sessions at the same path "
                "(a shared filesystem)"
            ) from None
        except (ValueError, KeyError) as e:
            raise ImageFetchError(
                f"{self.path}: a worker on {socket.gethostname()} found no image where the "
                f"session had one ({e}); was the file changed during the run?"
            ) from None


def frame_features(fetch: ImageFetch, width: int) -> tuple[np.ndarray | None, tuple[int, int]]:
    """tasks.frame_features of a fetched image (the light stage, on a remote worker)."""
    from rig.annotate import tasks

    return tasks.frame_features(fetch()[0], width)
