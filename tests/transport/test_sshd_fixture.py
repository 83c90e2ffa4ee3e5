"""The loopback OpenSSH fixture itself: other suites (tilt deploy) build on it."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.sshd


def test_runs_a_command(sshd):
    status, out, err = sshd.run("echo hello; echo oops >&2; exit 3")
    assert (status, out, err) == (3, b"hello\n", b"oops\n")


def test_sftp_upload(sshd, tmp_path):
    src = tmp_path / "payload.txt"
    src.write_text("tilt firmware\n")
    dest = tmp_path / "uploaded.txt"
    with sshd.client() as c:
        sftp = c.open_sftp()
        sftp.put(str(src), str(dest))
        sftp.close()
    assert dest.read_text() == "tilt firmware\n"


def test_runs_this_python(sshd):
    status, out, _ = sshd.run(sshd.python_command("-c", "import rig; print('ok')"))
    assert (status, out) == (0, b"ok\n")
