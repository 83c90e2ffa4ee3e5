"""A real OpenSSH server on loopback, for tests of anything that talks SSH.

Used through the session fixture `sshd` in tests/conftest.py:

    def test_something(sshd):
        url = sshd.url("cat")                    # ssh://root@127.0.0.1:PORT?command=cat&...
        status, out, err = sshd.run("echo hi")  # (0, b"hi\\n", b"")
        with sshd.client() as c:                 # a connected paramiko.SSHClient
            c.open_sftp().put(local, remote)

What it sets up, all in one temp directory: an ed25519 host key, a client key
pair whose public half is the only authorized key, a known_hosts file holding
the host key under `[127.0.0.1]:PORT` (so RejectPolicy is exercised for real),
and an sshd_config with key-only auth, `StrictModes no` (temp dirs are not
0700-owned the way sshd likes) and `PermitRootLogin yes` (CI runs as root).
The remote user is the user running the tests. Commands run with sshd's default
PATH, so run Python as `sshd.python` (this interpreter, absolute path).
"""

from __future__ import annotations

import contextlib
import getpass
import os
import shlex
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlencode


class SshdUnavailable(RuntimeError):
    """No sshd/ssh-keygen binary here: tests skip (or fail under RIG_REQUIRE_SSHD=1)."""


def find_sshd() -> str | None:
    found = shutil.which("sshd")
    if found:
        return found
    for candidate in ("/usr/sbin/sshd", "/usr/local/sbin/sshd"):
        if os.access(candidate, os.X_OK):
            return candidate
    return None


@dataclass
class SshdServer:
    host: str
    port: int
    user: str
    client_key: Path  # private key (unencrypted ed25519) accepted by the server
    known_hosts: Path  # holds the server's host key for [host]:port
    workdir: Path
    log_path: Path
    python: str = sys.executable  # absolute path: the remote PATH is sshd's default
    _proc: subprocess.Popen[bytes] | None = field(default=None, repr=False)

    def url(self, command: str, **options: str) -> str:
        """An ssh:// transport URL that runs `command` on this server."""
        query = {
            "command": command,
            "known_hosts": str(self.known_hosts),
            "key": str(self.client_key),
            **options,
        }
        return f"ssh://{self.user}@{self.host}:{self.port}?{urlencode(query)}"

    def python_command(self, *args: str) -> str:
        """A shell command line running this interpreter with `args`."""
        return shlex.join([self.python, *args])

    @contextlib.contextmanager
    def client(self, timeout_s: float = 10.0) -> Any:
        """A connected paramiko.SSHClient (host key verified), closed on exit."""
        import paramiko

        c = paramiko.SSHClient()
        c.load_host_keys(str(self.known_hosts))
        c.set_missing_host_key_policy(paramiko.RejectPolicy())
        c.connect(
            self.host,
            port=self.port,
            username=self.user,
            key_filename=str(self.client_key),
            allow_agent=False,
            look_for_keys=False,
            timeout=timeout_s,
        )
        try:
            yield c
        finally:
            c.close()

    def run(self, command: str, timeout_s: float = 10.0) -> tuple[int, bytes, bytes]:
        """Run a command, wait for it; (exit status, stdout, stderr)."""
        with self.client(timeout_s) as c:
            _, out, err = c.exec_command(command, timeout=timeout_s)
            stdout, stderr = out.read(), err.read()
            return out.channel.recv_exit_status(), stdout, stderr

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self) -> None:
        if self._proc is None:
            return
        self._proc.terminate()
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=5)
        self._proc = None


def _keygen(path: Path) -> None:
    keygen = shutil.which("ssh-keygen")
    if keygen is None:
        raise SshdUnavailable("ssh-keygen not found (install openssh-client)")
    subprocess.run(
        [keygen, "-q", "-t", "ed25519", "-N", "", "-C", "rig-test", "-f", str(path)],
        check=True,
        capture_output=True,
    )


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _wait_banner(host: str, port: int, proc: subprocess.Popen[bytes], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            with socket.create_connection((host, port), timeout=0.5) as s:
                if s.recv(64).startswith(b"SSH-"):
                    return True
        except OSError:
            time.sleep(0.02)
    return False


_CONFIG = """\
Port {port}
ListenAddress {host}
HostKey {host_key}
AuthorizedKeysFile {authorized_keys}
PidFile {workdir}/sshd.pid
PubkeyAuthentication yes
PasswordAuthentication no
KbdInteractiveAuthentication no
PermitRootLogin yes
StrictModes no
UsePAM no
AllowUsers {user}
Subsystem sftp internal-sftp
MaxStartups 50
LogLevel VERBOSE
"""


def start_sshd(workdir: Path, host: str = "127.0.0.1", attempts: int = 3) -> SshdServer:
    """Start `sshd -D -e` on a free loopback port; raise SshdUnavailable if there is
    no server binary, RuntimeError (with sshd's log) if it will not come up."""
    sshd = find_sshd()
    if sshd is None:
        raise SshdUnavailable("no sshd binary (apt-get install openssh-server)")
    workdir.mkdir(parents=True, exist_ok=True)
    host_key = workdir / "ssh_host_ed25519_key"
    client_key = workdir / "client_ed25519"
    _keygen(host_key)
    _keygen(client_key)
    authorized_keys = workdir / "authorized_keys"
    authorized_keys.write_text((workdir / "client_ed25519.pub").read_text())
    os.chmod(client_key, 0o600)
    if os.geteuid() == 0:
        # sshd refuses to start without its privilege-separation directory.
        Path("/run/sshd").mkdir(mode=0o755, exist_ok=True)
    host_pub = " ".join((workdir / "ssh_host_ed25519_key.pub").read_text().split()[:2])
    user = getpass.getuser()
    log_path = workdir / "sshd.log"
    last_log = ""
    for _ in range(attempts):
        port = _free_port(host)  # a small race with other binders: hence the retries
        config = workdir / "sshd_config"
        config.write_text(
            _CONFIG.format(
                port=port,
                host=host,
                host_key=host_key,
                authorized_keys=authorized_keys,
                workdir=workdir,
                user=user,
            )
        )
        known_hosts = workdir / "known_hosts"
        known_hosts.write_text(f"[{host}]:{port} {host_pub}\n")
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                [sshd, "-D", "-e", "-f", str(config)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        if _wait_banner(host, port, proc, timeout_s=10.0):
            return SshdServer(
                host=host,
                port=port,
                user=user,
                client_key=client_key,
                known_hosts=known_hosts,
                workdir=workdir,
                log_path=log_path,
                _proc=proc,
            )
        proc.kill()
        proc.wait(timeout=5)
        last_log = log_path.read_text(errors="replace")
    raise RuntimeError(f"sshd ({sshd}) did not come up on {host}; its log:\n{last_log}")
