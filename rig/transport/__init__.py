"""URL → byte stream.

`serial:///dev/ttyACM0?baud=115200` (also Bluetooth `/dev/rfcommN` and pty paths),
`tcp://host:port`, `ssh://user@host[:port]?command=...` (a command run on the far
side, its stdin/stdout is the stream), `mem://NAME` (an in-memory pair for tests).
Every read has a timeout; a link that dies raises TransportError naming the URL.

Backends live one module each and are imported only when their scheme is opened,
so `import rig.transport` never pulls in pyserial or paramiko.
"""

from __future__ import annotations

import importlib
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


DEFAULT_TIMEOUT_S = 5.0

# scheme -> "module:function(url, timeout_s) -> Transport"
_BACKENDS: dict[str, str] = {
    "serial": "rig.transport.serialport:open_serial",
    "tcp": "rig.transport.tcp:open_tcp",
    "ssh": "rig.transport.ssh:open_ssh",
    "mem": "rig.transport.mem:open_mem",
}


# scheme -> "module:function(url, default_port)": the same checks as opening, no I/O
_CHECKERS: dict[str, str] = {
    "serial": "rig.transport.serialport:check_serial",
    "tcp": "rig.transport.tcp:check_tcp",
    "ssh": "rig.transport.ssh:check_ssh",
    "mem": "rig.transport.mem:check_mem",
}


def _did_you_mean(url: str) -> str:
    """A hint for the two slips people make: a bare device path, a bare host:port."""
    if url.startswith("/"):
        return f"; for a serial device or Bluetooth rfcomm write serial://{url}"
    host, sep, port = url.rpartition(":")
    if sep and host and port.isdigit() and "/" not in url:
        return f"; for a TCP socket write tcp://{url}"
    return ""


def scheme_of(url: str) -> str:
    scheme, sep, _ = url.partition("://")
    if not sep or not scheme:
        raise TransportError(
            f"{url!r} is not a transport URL (expected one of "
            f"{', '.join(s + '://' for s in _BACKENDS)}){_did_you_mean(url)}"
        )
    return scheme.lower()


def check_url(url: str, default_port: int | None = None) -> None:
    """Refuse a malformed URL at once, with the same message opening it would give,
    without touching the network or a device: for clients that connect in the
    background (and retry), so a typo is not mistaken for a device that is down.
    `default_port` is the port a `tcp://HOST` URL without one would use."""
    scheme = scheme_of(url)
    target = _CHECKERS.get(scheme)
    if target is None:
        raise TransportError(
            f"{url}: unknown transport scheme {scheme!r} (known: {', '.join(sorted(_BACKENDS))})"
        )
    module, func = target.split(":")
    getattr(importlib.import_module(module), func)(url, default_port)


def open_transport(url: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> Transport:
    """Open the link a URL names. `timeout_s` bounds connecting (TCP connect, SSH
    handshake and authentication, opening a serial port) and every write; reads take
    their own timeout. Raises TransportError (or TransportTimeout) naming the URL."""
    scheme = scheme_of(url)
    target = _BACKENDS.get(scheme)
    if target is None:
        raise TransportError(
            f"{url}: unknown transport scheme {scheme!r} (known: {', '.join(sorted(_BACKENDS))})"
        )
    module, func = target.split(":")
    opener = getattr(importlib.import_module(module), func)
    transport: Transport = opener(url, timeout_s)
    return transport


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "Transport",
    "TransportError",
    "TransportTimeout",
    "check_url",
    "open_transport",
    "scheme_of",
]
