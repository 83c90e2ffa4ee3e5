"""`ssh://user@host[:port]?command=CMD[&known_hosts=FILE][&key=FILE][&pty=0]`.

Runs CMD on the far side over one paramiko session channel; the command's stdin
and stdout are the byte stream (the Khepera IV runs `kh4server` this way).

Security choices, deliberately not configurable:
- Host keys are checked against `known_hosts` (default `~/.ssh/known_hosts` and
  `/etc/ssh/ssh_known_hosts`) with RejectPolicy: an unknown or changed key fails.
- Authentication by key only: `key=FILE` (unencrypted, or load it into ssh-agent),
  else the agent and `~/.ssh/id_*`. A password in the URL is refused, never used.

`pty=1` asks for a remote terminal, for servers that insist on a tty; the far tty
is then cooked (echo, CR/LF mapping), so wrap the command in `stty raw -echo;`.
stderr of the command is kept (last 2 kB) to explain a link that ends.
"""

from __future__ import annotations

import os
import select
import time
from typing import Any

from rig.transport import TransportError, TransportTimeout
from rig.transport.url import ParsedUrl, parse

_OPTIONS = {"command", "known_hosts", "key", "pty"}
_STDERR_KEEP = 2048


class SshTransport:
    def __init__(self, url: str, client: Any, channel: Any) -> None:
        self.url = url
        self._client = client
        self._chan = channel
        self._stderr = bytearray()
        self._closed = False

    def fileno(self) -> int:
        return int(self._chan.fileno())

    def write(self, data: bytes) -> None:

        if self._closed:
            raise TransportError(f"{self.url}: link closed")
        try:
            self._chan.sendall(data)
        except TimeoutError as e:
            raise TransportTimeout(f"{self.url}: the remote side stopped accepting data") from e
        except (OSError, EOFError) as e:
            # Usually the remote command has exited: say so, with its status and stderr.
            if self._chan.closed or self._chan.eof_received:
                raise TransportError(f"{self.url}: {self._why_ended()}") from e
            raise TransportError(f"{self.url}: write failed: {e or 'channel closed'}") from e

    def read(self, max_bytes: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout_s)
        chan = self._chan
        while True:
            if self._closed:
                raise TransportError(f"{self.url}: link closed")
            self._collect_stderr()
            # recv() only when data is buffered, so reads never touch the channel
            # timeout that sendall() uses from a possibly different thread.
            if chan.recv_ready():
                data: bytes = chan.recv(max_bytes)
                if data:
                    return data
            if chan.eof_received or chan.closed or not self._transport_active():
                raise TransportError(f"{self.url}: {self._why_ended()}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TransportTimeout(f"{self.url}: nothing received in {timeout_s:.3g} s")
            try:
                select.select([chan], [], [], min(left, 0.05))
            except (OSError, ValueError):
                continue

    def _transport_active(self) -> bool:
        # None once the client was closed (possibly by another thread).
        transport = self._client.get_transport()
        return transport is not None and bool(transport.is_active())

    def _collect_stderr(self) -> None:
        while self._chan.recv_stderr_ready():
            self._stderr += self._chan.recv_stderr(4096)
            del self._stderr[:-_STDERR_KEEP]

    def _why_ended(self) -> str:
        # The exit status arrives just after EOF; wait a moment for it.
        t_end = time.monotonic() + 0.3
        while not self._chan.exit_status_ready() and time.monotonic() < t_end:
            time.sleep(0.01)
        self._collect_stderr()
        msg = "the remote command ended"
        if self._chan.exit_status_ready():
            msg += f" with exit status {self._chan.recv_exit_status()}"
        elif not self._transport_active():
            msg = "the SSH connection dropped"
        err = self._stderr.decode("utf-8", "replace").strip()
        if err:
            msg += f"; its stderr: {err[-400:]}"
        return msg

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._chan.close()
        finally:
            self._client.close()


def _load_host_keys(client: Any, url: str, known_hosts: str | None) -> None:
    if known_hosts:
        path = os.path.expanduser(known_hosts)
        try:
            client.load_host_keys(path)
        except OSError as e:
            raise TransportError(f"{url}: cannot read known_hosts file {path}: {e}") from e
        return
    client.load_system_host_keys()  # ~/.ssh/known_hosts, silently absent
    if os.path.exists("/etc/ssh/ssh_known_hosts"):
        client.load_system_host_keys("/etc/ssh/ssh_known_hosts")


def _parse_ssh(url: str) -> tuple[ParsedUrl, dict[str, str], str]:
    u = parse(url, "ssh")
    if u.password is not None:
        raise TransportError(
            f"ssh://{u.user}@{u.host}: passwords are never taken from a URL or config; "
            "install a key (authorized_keys on the robot) and use key=FILE or ssh-agent"
        )
    q = u.take(_OPTIONS)
    if not u.host:
        raise TransportError(f"{url}: expected ssh://USER@HOST[:PORT]?command=...")
    if u.path not in ("", "/"):
        raise TransportError(f"{url}: put the remote command in ?command=..., not in the path")
    command = q.get("command")
    if not command:
        raise TransportError(f"{url}: needs ?command=... (the program to run on the far side)")
    u.flag("pty", False)
    return u, q, command


def check_ssh(url: str, default_port: int | None = None) -> None:
    _parse_ssh(url)


def open_ssh(url: str, timeout_s: float) -> SshTransport:
    u, q, command = _parse_ssh(url)

    import paramiko

    client = paramiko.SSHClient()
    _load_host_keys(client, url, q.get("known_hosts"))
    client.set_missing_host_key_policy(paramiko.RejectPolicy())
    key = os.path.expanduser(q["key"]) if q.get("key") else None
    if key and not os.path.exists(key):
        raise TransportError(f"{url}: key file {key} not found")
    port = u.port or 22
    where = f"{u.host}:{port}"
    try:
        client.connect(
            u.host,
            port=port,
            username=u.user,
            password=None,
            key_filename=key,
            allow_agent=key is None,
            look_for_keys=key is None,
            timeout=timeout_s,
            banner_timeout=timeout_s,
            auth_timeout=timeout_s,
            channel_timeout=timeout_s,
        )
        transport = client.get_transport()
        chan = transport.open_session(timeout=timeout_s)
        if u.flag("pty", False):
            chan.get_pty(term="dumb")
        chan.settimeout(timeout_s)  # bounds sendall(); reads use their own deadline
        chan.exec_command(command)
    except paramiko.BadHostKeyException as e:
        client.close()
        raise TransportError(
            f"{url}: host key of {where} does NOT match known_hosts ({e}); refusing to connect"
        ) from e
    except paramiko.PasswordRequiredException as e:
        client.close()
        raise TransportError(f"{url}: key {key} is encrypted; load it into ssh-agent") from e
    except paramiko.AuthenticationException as e:
        client.close()
        raise TransportError(f"{url}: authentication as {u.user!r} on {where} failed: {e}") from e
    except paramiko.SSHException as e:
        client.close()
        # RejectPolicy's wording: "Server '[host]:port' not found in known_hosts".
        hint = ""
        if "known_hosts" in str(e):
            hint = (
                f" (add it after checking its fingerprint: ssh-keyscan -p {port} {u.host} "
                f">> {q.get('known_hosts') or '~/.ssh/known_hosts'})"
            )
        raise TransportError(f"{url}: SSH to {where} failed: {e}{hint}") from e
    except TimeoutError as e:
        client.close()
        raise TransportTimeout(f"{url}: no SSH answer from {where} in {timeout_s:.3g} s") from e
    except (OSError, EOFError) as e:
        client.close()
        raise TransportError(f"{url}: cannot reach {where}: {e}") from e
    return SshTransport(url, client, chan)
