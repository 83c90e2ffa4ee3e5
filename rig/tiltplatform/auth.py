"""The PC side of the firmware's shared-secret challenge-response (PROTOCOL.md,
"Exposure and authentication"), and the secret file both sides read.

The firmware keeps its own copy of the two macs (it runs on the Pi without this
package); tests check the two agree by authenticating against the firmware.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from pathlib import Path

from rig.devices import DeviceError

CLIENT_TAG = b"tiltfw-auth-1|"
SERVER_TAG = b"tiltfw-server-1|"
MIN_SECRET_BYTES = 16


class SecretFileError(DeviceError):
    """The secret file is missing, unreadable, too short or readable by others. The
    message names the file, never its content."""


def client_mac(secret: bytes, nonce: str) -> str:
    return hmac.new(secret, CLIENT_TAG + nonce.encode("ascii"), hashlib.sha256).hexdigest()


def server_mac(secret: bytes, nonce: str, cnonce: str) -> str:
    msg = SERVER_TAG + nonce.encode("ascii") + b"|" + cnonce.encode("ascii")
    return hmac.new(secret, msg, hashlib.sha256).hexdigest()


def read_secret(path: str | Path) -> bytes:
    path = Path(path).expanduser()
    try:
        data = path.read_bytes().strip()
        mode = path.stat().st_mode
    except OSError as e:
        raise SecretFileError(f"{path}: cannot read the tilt secret file ({e.strerror})") from None
    if len(data) < MIN_SECRET_BYTES:
        raise SecretFileError(f"{path}: the tilt secret must be at least {MIN_SECRET_BYTES} bytes")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SecretFileError(f"{path}: readable by others; chmod 600 {path}")
    return data


def ensure_secret(path: str | Path) -> tuple[bytes, bool]:
    """The secret in `path`, creating it (32 random bytes as hex, mode 600) if absent.
    Returns (secret, created)."""
    path = Path(path).expanduser()
    if path.exists():
        return read_secret(path), False
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        why = e.strerror
        raise SecretFileError(f"{path}: cannot create the tilt secret file ({why})") from None
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(secrets.token_hex(32) + "\n")
    return read_secret(path), True
