"""Sessions: MCAP files that are the only contract between capture and annotation."""

from rig.session.reader import SessionError, SessionReader
from rig.session.writer import SessionWriter

__all__ = ["SessionError", "SessionReader", "SessionWriter"]
