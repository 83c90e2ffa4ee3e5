"""Sessions: MCAP files that are the only contract between capture and annotation."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from rig.session.reader import SessionError, SessionReader
from rig.session.writer import SessionWriter

if TYPE_CHECKING:
    from rig.session.frames import read


def __getattr__(name: str) -> Any:
    # rig.session.read (the DataFrame reader) loads pandas on first use only, so
    # recording a session never imports it
    if name == "read":
        from rig.session.frames import read

        return read
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["SessionError", "SessionReader", "SessionWriter", "read"]
