"""ssh:// against a real OpenSSH server: host keys enforced, keys only, clear endings."""

from __future__ import annotations

import pytest

from rig.transport import TransportError, TransportTimeout, open_transport
from rig.transport.stream import StreamReader

pytestmark = pytest.mark.sshd


def test_echo_through_remote_cat(sshd):
    t = open_transport(sshd.url("cat"), timeout_s=5)
    try:
        r = StreamReader(t)
        t.write(b"R\n")
        assert r.read_until(b"\n", 3) == b"R\n"
        payload = bytes(range(256)) * 64  # binary-clean, larger than one packet
        t.write(payload)
        assert r.read_exactly(len(payload), 5) == payload
    finally:
        t.close()


def test_silent_remote_times_out(sshd):
    t = open_transport(sshd.url("sleep 30"), timeout_s=5)
    try:
        with pytest.raises(TransportTimeout, match=r"ssh://.*nothing received"):
            t.read(10, 0.2)
    finally:
        t.close()


def test_remote_exit_names_status_and_stderr(sshd):
    t = open_transport(sshd.url("echo no such robot server >&2; exit 127"), timeout_s=5)
    try:
        with pytest.raises(TransportError, match=r"exit status 127.*no such robot server"):
            t.read(10, 3)
    finally:
        t.close()


def test_unknown_host_key_is_rejected(sshd, tmp_path):
    empty = tmp_path / "known_hosts"
    empty.write_text("")
    url = sshd.url("cat", known_hosts=str(empty))
    with pytest.raises(TransportError, match="not found in known_hosts"):
        open_transport(url, timeout_s=5)


def test_changed_host_key_is_rejected(sshd, tmp_path):
    other_pub = (sshd.workdir / "client_ed25519.pub").read_text().split()[:2]
    wrong = tmp_path / "known_hosts"
    wrong.write_text(f"[{sshd.host}]:{sshd.port} {' '.join(other_pub)}\n")
    with pytest.raises(TransportError, match="does NOT match"):
        open_transport(sshd.url("cat", known_hosts=str(wrong)), timeout_s=5)


def test_wrong_key_fails_authentication(sshd, tmp_path):
    import shutil
    import subprocess

    key = tmp_path / "stranger"
    keygen = shutil.which("ssh-keygen") or "ssh-keygen"
    subprocess.run([keygen, "-q", "-t", "ed25519", "-N", "", "-f", str(key)], check=True)
    with pytest.raises(TransportError, match="authentication"):
        open_transport(sshd.url("cat", key=str(key)), timeout_s=5)


def test_password_in_url_is_refused_before_connecting(sshd):
    url = sshd.url("cat").replace(f"{sshd.user}@", f"{sshd.user}:secret@")
    with pytest.raises(TransportError, match="passwords are never taken") as exc:
        open_transport(url, timeout_s=5)
    assert "secret" not in str(exc.value)


def test_command_is_required():
    with pytest.raises(TransportError, match=r"needs \?command="):
        open_transport("ssh://root@127.0.0.1:1", timeout_s=1)


def test_link_killed_mid_stream(sshd):
    t = open_transport(sshd.url("head -c 3"), timeout_s=5)
    try:
        t.write(b"abcdef")
        got = b""
        with pytest.raises(TransportError, match="exit status 0"):
            while True:
                got += t.read(10, 3)
        assert got == b"abc"
    finally:
        t.close()
