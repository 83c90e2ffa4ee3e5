"""The memory a process pool costs: its workers fork before any session is read (a
forked worker keeps a private copy of every page the main process held when it
forked), and the main process, which only reads, pairs and writes, gives freed
memory back (rig.annotate.heap) rather than keeping it as the workers do."""

from __future__ import annotations

import multiprocessing

import pytest

from rig.annotate import heap, pipeline


class _Stop(Exception):
    pass


def _probe(seen: list[int]) -> type[pipeline.FrameStream]:
    class Probe(pipeline.FrameStream):
        def __iter__(self):  # type: ignore[no-untyped-def]
            seen.append(len(multiprocessing.active_children()))
            raise _Stop
            yield  # a generator, as FrameStream's own __iter__

    return Probe


def test_workers_fork_before_the_first_record_is_read(grasp_session, tmp_path, monkeypatch):
    before = len(multiprocessing.active_children())
    seen: list[int] = []
    monkeypatch.setattr(pipeline, "FrameStream", _probe(seen))
    with pytest.raises(_Stop):
        pipeline.annotate([grasp_session], pipeline.Options(out=tmp_path / "ds", workers=2))
    assert [n - before for n in seen] == [2]


def test_the_main_process_returns_freed_memory_before_its_workers_fork(
    grasp_session, tmp_path, monkeypatch
):
    """Set before the fork, so the workers start from it and then take their own
    (tasks.init_worker keeps freed memory); never for work done in this process."""
    calls: list[tuple[str, int]] = []
    real = heap.return_freed_memory

    def spy() -> bool:
        calls.append(("main", len(multiprocessing.active_children())))
        return real()

    monkeypatch.setattr(pipeline, "return_freed_memory", spy)
    monkeypatch.setattr(pipeline, "FrameStream", _probe([]))
    before = len(multiprocessing.active_children())
    with pytest.raises(_Stop):
        pipeline.annotate([grasp_session], pipeline.Options(out=tmp_path / "a", workers=2))
    assert calls == [("main", before)]
    calls.clear()
    for executor, workers in (("inline", 0), ("thread", 2)):
        with pytest.raises(_Stop):
            pipeline.annotate(
                [grasp_session],
                pipeline.Options(out=tmp_path / executor, workers=workers, executor=executor),
            )
    assert calls == []


def test_the_heap_settings_take_on_glibc():
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert heap.return_freed_memory()
    assert heap.keep_freed_memory()  # as the workers (and an inline run) set it back


def test_the_heap_settings_start_no_process(monkeypatch):
    # every worker sets them as it starts: a subprocess there (ctypes.util.find_library
    # runs ldconfig) is a fork per worker, and a child orphaned if the worker is ended
    import subprocess

    def refuse(*a: object, **k: object) -> None:
        raise AssertionError("a subprocess was started")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    assert heap.keep_freed_memory()
