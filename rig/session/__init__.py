"""Sessions: MCAP files that are the only contract between capture and annotation."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.session.frames import read
    from rig.session.reader import SessionError, SessionReader
    from rig.session.writer import SessionWriter

# each name is imported on first use: recording a session (its own process, too) never
# loads the reader, and rig.session.read (the DataFrame reader) alone loads pandas
_LAZY = {
    "read": "rig.session.frames",
    "SessionError": "rig.session.reader",
    "SessionReader": "rig.session.reader",
    "SessionWriter": "rig.session.writer",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = ["SessionError", "SessionReader", "SessionWriter", "read"]
