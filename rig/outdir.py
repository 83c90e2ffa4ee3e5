"""An output folder built beside its final place and swapped in only when whole.

`rig annotate` used to clear the dataset folder and then write into it, so a
run that failed half-way (a bad session, a full disk, Ctrl-C) left the
previous dataset deleted and the new one half-made. Here the new folder is
built as a hidden sibling (same file system, so the swap is a rename); on
success the two folders are exchanged in one step (Linux renameat2
RENAME_EXCHANGE, or two renames where that is missing) and the old one is
deleted; on failure the sibling is deleted and the final folder was never
touched.

Files in the final folder that the tool does not manage (a user's notes, a
training run's output) are moved into the new folder just before the swap, so
they survive it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import shutil
import uuid
from collections.abc import Collection
from pathlib import Path
from types import TracebackType

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


class OutputDirError(RuntimeError):
    """One line saying which folder and what is wrong with it."""


def os_problem(e: OSError, where: Path | str) -> str:
    """One line for a person from an OSError met while writing `where`."""
    if e.errno == errno.ENOSPC:
        return f"{where}: no space left on the device"
    if e.errno == errno.EDQUOT:
        return f"{where}: disk quota exceeded"
    if e.errno == errno.EFBIG:
        return f"{where}: file too large for this file system or for the process's limit"
    if e.errno in (errno.EACCES, errno.EPERM):
        return f"{where}: permission denied"
    if e.errno == errno.EROFS:
        return f"{where}: read-only file system"
    exists_as_file = Path(where).exists() and not Path(where).is_dir()
    if e.errno in (errno.EEXIST, errno.ENOTDIR) and exists_as_file:
        return f"{where} is a file, not a folder"
    name = f" ({e.filename})" if e.filename and str(e.filename) != str(where) else ""
    return f"{where}: {e.strerror or e}{name}"


def _remove_abandoned(parent: Path, name: str) -> None:
    """Staged folders left by a run that was killed (kill -9, power cut): their owner
    file names a process that is gone. A live run's folder is left alone."""
    for p in parent.glob(f".{name}.new-*"):
        if p.suffix == ".pid" or not p.is_dir():
            continue
        try:
            pid = int(_owner(p).read_text().strip())
        except (OSError, ValueError):
            continue  # not ours, or being created: leave it
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
            _owner(p).unlink(missing_ok=True)
        except PermissionError:
            pass  # another user's live process


def _owner(staged: Path) -> Path:
    """Beside a staged folder (not in it: the dataset must hold only what it says)."""
    return staged.with_name(staged.name + ".pid")


def _sibling(parent: Path, name: str, what: str) -> Path:
    return parent / f".{name}.{what}-{uuid.uuid4().hex[:10]}"


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths; False where the kernel or libc cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def check_output_file(path: Path) -> None:
    """Before anything moves: can `path` be written? Creates missing parent folders
    (as the session writer would) and a scratch file beside it, removed at once.
    Raises OutputDirError naming the folder and the reason."""
    parent = path.absolute().parent
    if path.is_dir():
        raise OutputDirError(f"{path} is a folder; give a file name")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputDirError(os_problem(e, _first_missing(parent) or parent)) from None
    probe = _sibling(parent, path.name, "probe")
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputDirError(os_problem(e, parent)) from None


def _first_missing(folder: Path) -> Path | None:
    """The deepest existing ancestor that is not a folder, if any (`/etc/passwd/x`)."""
    for p in [folder, *folder.parents]:
        if p.exists():
            return p if not p.is_dir() else None
    return None


class StagedDir:
    """`with StagedDir(final, managed, marker) as stage:` write into `stage.path`, then
    `stage.commit()`. Leaving the block without commit deletes the staged folder.

    `managed`: the top-level names this tool writes (replaced by the new folder);
    `marker`: a file whose presence says the folder was written by this tool; a
    non-empty folder without it is refused, so nobody's folder is swapped away."""

    def __init__(self, final: Path, managed: Collection[str], marker: str) -> None:
        self.final = final
        self.managed = frozenset(managed) | {marker}
        self.marker = marker
        self.path: Path = final
        self.replaced: list[str] = []  # what of a previous export the commit replaces
        self._committed = False

    def __enter__(self) -> StagedDir:
        final = self.final
        if final.exists() and not final.is_dir():
            raise OutputDirError(f"{final} exists and is not a folder")
        try:
            entries = list(final.iterdir()) if final.exists() else []
        except OSError as e:
            raise OutputDirError(os_problem(e, final)) from None
        if entries and not (final / self.marker).exists():
            raise OutputDirError(
                f"{final} is not empty and was not written by `rig annotate`; choose a new or "
                "empty folder"
            )
        for p in sorted(entries):
            if p.name in self.managed and p.name != self.marker:
                self.replaced.append(p.name + "/" if p.is_dir() else p.name)
        parent = final.absolute().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            _remove_abandoned(parent, final.name)
            self.path = _sibling(parent, final.name, "new")
            os.mkdir(self.path)  # not mkdtemp: the dataset gets the umask's mode, not 0700
            _owner(self.path).write_text(f"{os.getpid()}\n")
        except OSError as e:
            where = parent if not parent.is_dir() or not os.access(parent, os.W_OK) else final
            raise OutputDirError(os_problem(e, where)) from None
        return self

    def commit(self) -> None:
        """Put the staged folder in place of the final one (keeping unmanaged files)."""
        final, new = self.final, self.path
        try:
            if not final.exists():
                os.rename(new, final)
            else:
                moved = self._adopt_unmanaged(final, new)
                try:
                    self._swap(final, new)
                except BaseException:
                    for name in moved:  # give the user's files back
                        with contextlib.suppress(OSError):
                            os.rename(new / name, final / name)
                    raise
                shutil.rmtree(new, ignore_errors=True)  # now the old folder
        except OSError as e:
            raise OutputDirError(os_problem(e, final)) from None
        self._committed = True

    def _adopt_unmanaged(self, final: Path, new: Path) -> list[str]:
        moved = []
        for p in sorted(final.iterdir()):
            if p.name in self.managed or (p.is_file() and p.suffix == ".cache"):
                continue
            os.rename(p, new / p.name)
            moved.append(p.name)
        for cache in new.rglob("*.cache"):  # anything a dataset loader left behind
            with contextlib.suppress(OSError):
                cache.unlink()
        return moved

    @staticmethod
    def _swap(final: Path, new: Path) -> None:
        if _exchange(new, final):
            return
        old = _sibling(final.absolute().parent, final.name, "old")
        os.rename(final, old)
        try:
            os.rename(new, final)
        except BaseException:
            os.rename(old, final)
            raise
        os.rename(old, new)  # so the caller deletes the old folder under the staged name

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.path == self.final:
            return
        if not self._committed:
            shutil.rmtree(self.path, ignore_errors=True)
        _owner(self.path).unlink(missing_ok=True)


__all__ = ["OutputDirError", "StagedDir", "check_output_file", "os_problem"]
