"""URL → byte stream.

`serial:///dev/ttyACM0?baud=115200` (also Bluetooth `/dev/rfcommN`),
`tcp://host:port`, `ssh://user@host[:port]` (a command run on the far side),
`mem://NAME` (an in-memory pair for tests). Every read has a timeout; a link
that dies raises TransportError naming the URL.
"""

from __future__ import annotations

from typing import Protocol

from rig.devices import DeviceError, DeviceTimeout


class TransportError(DeviceError):
    """The link failed (closed, unplugged, refused). The message names the URL."""


class TransportTimeout(DeviceTimeout):
    """Nothing arrived in time. The message names the URL."""


class Transport(Protocol):
    url: str

    def write(self, data: bytes) -> None: ...

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        """Return 1..max_bytes bytes as soon as any arrive; raise TransportTimeout if none
        arrive within timeout_s, TransportError if the link is closed."""
        ...

    def close(self) -> None: ...
