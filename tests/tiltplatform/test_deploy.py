"""`rig tilt deploy` against a real OpenSSH server on loopback (tests/sshd_server.py).

sshd here has no systemd, so the restart command starts the uploaded bundle with
--fake-hardware in the background (and kills the previous one by its pid file);
everything else is the production path: SFTP upload to a temporary name, rename,
unit rendering, and the hello check over TCP that the new build answers.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import socket
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner
from sshd_server import SshdServer

from rig.cli import main
from rig.tiltplatform.bundle import build_bundle
from rig.tiltplatform.deploy import DeployError, DeployOptions, deploy
from rig.tiltplatform.emulator import firmware_dir

pytestmark = pytest.mark.sshd

# Background start for a server without systemd: what `systemctl restart` does on the Pi.
RESTART = (
    "cd {install_dir} && (if [ -f fw.pid ]; then kill $(cat fw.pid) 2>/dev/null; sleep 0.3; fi; "
    "nohup {python} {bundle} --fake-hardware --host 127.0.0.1 --port {port} --config {config} "
    "--calibration-file {calibration} --watchdog-s 0.5 > fw.log 2>&1 < /dev/null & "
    "echo $! > fw.pid)"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def pi_dir(tmp_path: Path) -> Iterator[Path]:
    d = tmp_path / "pi" / "tiltfw"
    yield d
    pid = d / "fw.pid"
    if pid.exists():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid.read_text().strip()), signal.SIGTERM)


def options(sshd: SshdServer, pi_dir: Path, known_hosts: Path, **kw: object) -> DeployOptions:
    base: dict[str, object] = dict(
        port=sshd.port,
        key_file=sshd.client_key,
        known_hosts=known_hosts,
        install_dir=str(pi_dir),
        firmware_port=free_port(),
        restart_cmd=RESTART,
        python=sshd.python,
        hello_timeout_s=15.0,
    )
    base.update(kw)
    return DeployOptions(**base)  # type: ignore[arg-type]


def test_deploy_uploads_restarts_and_checks_hello(sshd: SshdServer, pi_dir: Path) -> None:
    opts = options(sshd, pi_dir, sshd.known_hosts)
    report = deploy(f"{sshd.user}@{sshd.host}", opts)
    bundle = build_bundle(firmware_dir())
    assert report.build == bundle.build and report.hello["build"] == bundle.build
    assert report.hello["servos"] == "fake" and report.hello["watchdog_s"] == 0.5
    assert report.config_uploaded and not report.host_key_recorded
    assert set(report.steps_s) == {"bundle", "connect", "upload", "restart", "hello"}
    # What landed on the "Pi": the bundle (a zipapp), the rendered unit, the config;
    # no temporary upload left behind.
    names = sorted(p.name for p in pi_dir.iterdir())
    assert [n for n in names if ".tmp-" in n] == []
    assert {"tiltfw.pyz", "tiltfw.service", "tiltfw.json", "fw.pid", "fw.log"} <= set(names)
    assert (pi_dir / "tiltfw.pyz").read_bytes() == bundle.data
    with zipfile.ZipFile(pi_dir / "tiltfw.pyz") as z:
        assert z.read("tiltfw/BUILD").decode().strip() == bundle.build
    unit = (pi_dir / "tiltfw.service").read_text()
    assert not re.search(r"@[A-Z_]+@", unit)  # every placeholder filled in
    assert f"ExecStart={sshd.python} {pi_dir}/tiltfw.pyz --config {pi_dir}/tiltfw.json" in unit
    assert f"User={sshd.user}" in unit


def test_redeploy_replaces_the_running_firmware(
    sshd: SshdServer, pi_dir: Path, tmp_path: Path
) -> None:
    opts = options(sshd, pi_dir, sshd.known_hosts)
    first = deploy(f"{sshd.user}@{sshd.host}", opts)
    pid_before = (pi_dir / "fw.pid").read_text()
    # A changed firmware has a new build id: hello must come from the new process.
    changed = tmp_path / "fw-copy"
    shutil.copytree(firmware_dir(), changed, ignore=shutil.ignore_patterns("__pycache__"))
    with (changed / "tiltfw" / "__init__.py").open("a") as f:
        f.write("# local change\n")
    (pi_dir / "tiltfw.json").write_text('{"watchdog_s": 0.7}')  # the Pi's own config...
    second = deploy(
        f"{sshd.user}@{sshd.host}",
        options(sshd, pi_dir, sshd.known_hosts, firmware=changed, firmware_port=opts.firmware_port),
    )
    assert second.build != first.build and second.hello["build"] == second.build
    assert (pi_dir / "fw.pid").read_text() != pid_before
    assert not second.config_uploaded  # ...is kept
    assert (pi_dir / "tiltfw.json").read_text() == '{"watchdog_s": 0.7}'


def test_unknown_host_key_is_refused_and_nothing_is_uploaded(
    sshd: SshdServer, pi_dir: Path, tmp_path: Path
) -> None:
    empty = tmp_path / "known_hosts"
    empty.write_text("")
    with pytest.raises(DeployError, match=r"not in .*known_hosts.*SHA256:.*--trust-new-host"):
        deploy(f"{sshd.user}@{sshd.host}", options(sshd, pi_dir, empty))
    assert not pi_dir.exists()
    assert empty.read_text() == ""


def test_trust_new_host_records_the_key(sshd: SshdServer, pi_dir: Path, tmp_path: Path) -> None:
    kh = tmp_path / "ssh" / "known_hosts"  # not there yet: created
    report = deploy(f"{sshd.user}@{sshd.host}", options(sshd, pi_dir, kh, trust_new_host=True))
    assert report.host_key_recorded
    expected = sshd.known_hosts.read_text().split()
    assert kh.read_text().split() == expected  # same "[127.0.0.1]:PORT ssh-ed25519 AAAA..." line
    # Next time the recorded key is enough, without the flag.
    again = deploy(f"{sshd.user}@{sshd.host}", options(sshd, pi_dir, kh, firmware_port=free_port()))
    assert not again.host_key_recorded


def test_changed_host_key_is_refused_even_with_trust(
    sshd: SshdServer, pi_dir: Path, tmp_path: Path
) -> None:
    kh = tmp_path / "known_hosts"
    other = "AAAAC3NzaC1lZDI1NTE5AAAAIOMqqnkVzrm0SdG6UOoqKLsabgH5C9okWi0dh2l9GKJl"
    kh.write_text(f"[{sshd.host}]:{sshd.port} ssh-ed25519 {other}\n")
    with pytest.raises(DeployError, match="CHANGED"):
        deploy(f"{sshd.user}@{sshd.host}", options(sshd, pi_dir, kh, trust_new_host=True))
    assert not pi_dir.exists()


def test_failing_restart_command_is_reported(sshd: SshdServer, pi_dir: Path) -> None:
    opts = options(sshd, pi_dir, sshd.known_hosts, restart_cmd="echo no systemd here >&2; exit 3")
    with pytest.raises(DeployError, match=r"status 3.*no systemd here"):
        deploy(f"{sshd.user}@{sshd.host}", opts)


def test_no_answer_after_restart_is_reported(sshd: SshdServer, pi_dir: Path) -> None:
    opts = options(sshd, pi_dir, sshd.known_hosts, restart_cmd="true", hello_timeout_s=0.5)
    with pytest.raises(DeployError, match="did not answer hello"):
        deploy(f"{sshd.user}@{sshd.host}", opts)


def test_cli_deploy(sshd: SshdServer, pi_dir: Path) -> None:
    port = free_port()
    result = CliRunner().invoke(
        main,
        [
            "tilt",
            "deploy",
            f"{sshd.user}@{sshd.host}",
            "--port",
            str(sshd.port),
            "--key",
            str(sshd.client_key),
            "--known-hosts",
            str(sshd.known_hosts),
            "--install-dir",
            str(pi_dir),
            "--firmware-port",
            str(port),
            "--python",
            sshd.python,
            "--restart-cmd",
            RESTART,
        ],
    )
    assert result.exit_code == 0, result.output
    assert "deployed tiltfw 0.1.0 build" in result.output
    status = CliRunner().invoke(main, ["tilt", "status", "--url", f"tcp://127.0.0.1:{port}"])
    assert status.exit_code == 0, status.output
    assert "firmware:  tiltfw 0.1.0 (build" in status.output


def test_deploy_provisions_the_shared_secret(
    sshd: SshdServer, pi_dir: Path, tmp_path: Path
) -> None:
    local = tmp_path / "pc" / "tilt.secret"
    restart = RESTART.replace("--watchdog-s 0.5", "--watchdog-s 0.5 {secret_args}")
    opts = options(sshd, pi_dir, sshd.known_hosts, restart_cmd=restart, secret_file=local)
    report = deploy(f"{sshd.user}@{sshd.host}", opts)
    assert report.hello["auth"]["required"] is True  # and check_hello authenticated
    assert local.stat().st_mode & 0o077 == 0
    remote = pi_dir / "tiltfw.secret"
    assert remote.read_bytes().strip() == local.read_bytes().strip()
    assert remote.stat().st_mode & 0o777 == 0o600
    unit = (pi_dir / "tiltfw.service").read_text()
    assert f"--secret-file {remote}" in unit
    assert local.read_text().strip() not in "\n".join(report.log)
    # The PC client, reading the same file, takes control.
    from rig.clock import SystemClock
    from rig.tiltplatform import open_client

    url = f"tcp://127.0.0.1:{opts.firmware_port}"
    client = open_client(url, SystemClock(), secret_file=str(local))
    try:
        assert client.request("level")["rate_dps"] > 0
    finally:
        client.close()
