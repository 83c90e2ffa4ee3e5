"""Shared-secret challenge-response, so the secret never crosses the network.

Each connection gets a random nonce in its `hello` reply. A client proves it
holds the secret by sending `auth` with mac = HMAC-SHA256(secret,
"tiltfw-auth-1|" + nonce) and a nonce of its own (cnonce); the firmware answers
with HMAC-SHA256(secret, "tiltfw-server-1|" + nonce + "|" + cnonce), so the
client knows it speaks to the real firmware and not an impostor that accepts
anything. Both macs are bound to this connection's nonce: one seen on the
network cannot be replayed on another connection. The channel itself is not
encrypted (state and commands travel in clear); see PROTOCOL.md.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat

from tiltfw.protocol import ErrorCode, ProtocolError

CLIENT_TAG = b"tiltfw-auth-1|"
SERVER_TAG = b"tiltfw-server-1|"
MIN_SECRET_BYTES = 16


def client_mac(secret: bytes, nonce: str) -> str:
    return hmac.new(secret, CLIENT_TAG + nonce.encode("ascii"), hashlib.sha256).hexdigest()


def server_mac(secret: bytes, nonce: str, cnonce: str) -> str:
    msg = SERVER_TAG + nonce.encode("ascii") + b"|" + cnonce.encode("ascii")
    return hmac.new(secret, msg, hashlib.sha256).hexdigest()


class SecretError(ValueError):
    pass


def load_secret(path: str) -> bytes:
    """The secret in `path` (surrounding whitespace ignored). Its content never goes
    into a message."""
    try:
        with open(path, "rb") as f:
            data = f.read().strip()
        mode = os.stat(path).st_mode
    except OSError as e:
        raise SecretError(f"{path}: cannot read the secret file ({e.strerror})") from None
    if len(data) < MIN_SECRET_BYTES:
        raise SecretError(f"{path}: the secret must be at least {MIN_SECRET_BYTES} bytes")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SecretError(f"{path}: readable by others; chmod 600 it")
    return data


class Authenticator:
    def __init__(self, secret: bytes | None) -> None:
        self._secret = secret

    @property
    def required(self) -> bool:
        return self._secret is not None

    @staticmethod
    def nonce() -> str:
        return os.urandom(16).hex()

    def hello(self, nonce: str, authed: bool) -> dict[str, object]:
        if self._secret is None:
            return {"required": False}
        return {"required": True, "nonce": nonce, "authenticated": authed}

    def check(self, nonce: str, mac: str, cnonce: str) -> dict[str, object]:
        """The reply to a valid `auth`; raises ProtocolError(unauthorized) otherwise."""
        if self._secret is None:
            raise ProtocolError(
                ErrorCode.UNAUTHORIZED, "auth: no secret is configured on this firmware"
            )
        if not hmac.compare_digest(client_mac(self._secret, nonce), mac.lower()):
            raise ProtocolError(ErrorCode.UNAUTHORIZED, "auth: wrong mac (not the shared secret)")
        return {"authenticated": True, "server_mac": server_mac(self._secret, nonce, cnonce)}
