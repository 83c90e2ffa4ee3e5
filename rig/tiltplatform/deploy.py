"""`rig tilt deploy USER@HOST`: put the firmware on the Pi and check it runs.

Steps: bundle the firmware (one zip), connect by SSH with host-key checking,
upload the bundle over SFTP to a temporary name and rename it into place
(atomic: a power cut leaves the old or the new firmware, never a mix), upload
the systemd unit the same way, upload the config only if asked or absent (it
holds the Pi's own calibration), run the restart command, then connect to the
firmware's TCP port and wait for a `hello` whose build id is the bundle's.

Security: unknown host keys are refused (paramiko RejectPolicy) unless the
caller passes trust_new_host, which records the key in the known_hosts file;
a changed key is always refused. Authentication is by key or agent only; there
is no password option anywhere. The default restart command uses `sudo -n`,
which fails instead of prompting when sudo would want a password.
"""

from __future__ import annotations

import contextlib
import posixpath
import secrets
import shlex
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.devices import DeviceError
from rig.tiltplatform.auth import client_mac, ensure_secret, server_mac
from rig.tiltplatform.bundle import Bundle, build_bundle
from rig.tiltplatform.emulator import firmware_dir
from rig.tiltplatform.protocol import LineSplitter, decode_reply, encode_auth, encode_request

UNIT_NAME = "tiltfw.service"
DEFAULT_RESTART = (
    "sudo -n install -m 0644 {unit} /etc/systemd/system/tiltfw.service"
    " && sudo -n systemctl daemon-reload"
    " && sudo -n systemctl enable tiltfw.service"
    " && sudo -n systemctl restart tiltfw.service"
)


class DeployError(DeviceError):
    pass


@dataclass(frozen=True)
class DeployOptions:
    port: int = 22
    key_file: Path | None = None
    known_hosts: Path | None = None  # default ~/.ssh/known_hosts
    trust_new_host: bool = False
    install_dir: str = "tiltfw"  # relative paths are under the remote user's home
    firmware_port: int = 8765
    # Shell command run on the Pi after the upload. Placeholders (shell-quoted):
    # {install_dir} {bundle} {unit} {config} {calibration} {python} {port} {secret_args}
    # ({secret_args}: `--secret-file PATH` when a secret is provisioned, else empty).
    restart_cmd: str = DEFAULT_RESTART
    python: str = "/usr/bin/python3"  # the Pi's interpreter, written into the unit
    config_file: Path | None = None  # upload this tiltfw.json (else keep the Pi's)
    hello_host: str | None = None  # where to reach the firmware; default: the SSH host
    connect_timeout_s: float = 10.0
    restart_timeout_s: float = 60.0
    hello_timeout_s: float = 20.0
    firmware: Path | None = None  # default: firmware/pi_zero of this checkout
    # Provision this shared secret (created on the PC if missing): uploaded beside the
    # firmware, mode 600, and the firmware started with it. None: control stays open.
    secret_file: Path | None = None


@dataclass(frozen=True)
class DeployReport:
    user: str
    host: str
    install_dir: str
    build: str
    version: str
    bundle_bytes: int
    seconds: float
    steps_s: dict[str, float]
    hello: dict[str, Any]
    host_key: str  # "ssh-ed25519 SHA256:..."
    host_key_recorded: bool = False
    config_uploaded: bool = False
    log: list[str] = field(default_factory=list)


def parse_target(target: str) -> tuple[str, str]:
    user, sep, host = target.rpartition("@")
    if not sep or not user or not host:
        raise DeployError(f"expected USER@HOST, got {target!r}")
    return user, host


def _fingerprint(key: Any) -> str:
    return f"{key.get_name()} {key.fingerprint}"


def _policies(known_hosts: Path, trust: bool) -> Any:
    import paramiko

    class Reject(paramiko.MissingHostKeyPolicy):  # type: ignore[misc]  # untyped base
        def missing_host_key(self, client: Any, hostname: str, key: Any) -> None:
            raise DeployError(
                f"{hostname} is not in {known_hosts} (its key: {_fingerprint(key)}). "
                "Check that fingerprint on the Pi "
                "(ssh-keygen -lf /etc/ssh/ssh_host_ed25519_key.pub), "
                "then re-run with --trust-new-host to record it."
            )

    class TrustAndRecord(paramiko.MissingHostKeyPolicy):  # type: ignore[misc]
        def __init__(self) -> None:
            self.recorded: str | None = None

        def missing_host_key(self, client: Any, hostname: str, key: Any) -> None:
            client.get_host_keys().add(hostname, key.get_name(), key)
            known_hosts.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            with known_hosts.open("a", encoding="ascii") as f:
                f.write(f"{hostname} {key.get_name()} {key.get_base64()}\n")
            self.recorded = _fingerprint(key)

    return TrustAndRecord() if trust else Reject()


def _connect(user: str, host: str, opts: DeployOptions, known_hosts: Path) -> tuple[Any, bool]:
    import paramiko

    client = paramiko.SSHClient()
    if known_hosts.exists():
        client.load_host_keys(str(known_hosts))
    policy = _policies(known_hosts, opts.trust_new_host)
    client.set_missing_host_key_policy(policy)
    where = f"{user}@{host}:{opts.port}"
    try:
        client.connect(
            host,
            port=opts.port,
            username=user,
            key_filename=str(opts.key_file) if opts.key_file else None,
            look_for_keys=opts.key_file is None,
            allow_agent=True,
            timeout=opts.connect_timeout_s,
            banner_timeout=opts.connect_timeout_s,
            auth_timeout=opts.connect_timeout_s,
        )
    except DeployError:
        client.close()
        raise
    except paramiko.BadHostKeyException as e:
        client.close()
        raise DeployError(
            f"{where}: host key has CHANGED: got {_fingerprint(e.key)}, {known_hosts} has "
            f"{_fingerprint(e.expected_key)}. Refusing (possible man-in-the-middle). If the Pi was "
            f"reinstalled, remove its old line from {known_hosts}."
        ) from None
    except paramiko.AuthenticationException as e:
        client.close()
        raise DeployError(
            f"{where}: key authentication failed ({e}); "
            "pass --key FILE or load the key into ssh-agent"
        ) from None
    except (OSError, paramiko.SSHException) as e:
        client.close()
        raise DeployError(f"{where}: cannot connect: {e}") from None
    recorded = getattr(policy, "recorded", None) is not None
    return client, recorded


def _makedirs(sftp: Any, path: str) -> None:
    parts = path.strip("/").split("/")
    cur = "/" if path.startswith("/") else ""
    for part in parts:
        cur = posixpath.join(cur, part) if cur else part
        try:
            sftp.stat(cur)
        except FileNotFoundError:
            sftp.mkdir(cur, mode=0o755)


def _atomic_put(sftp: Any, data: bytes, path: str, mode: int = 0o644) -> None:
    """Write to a hidden temporary name beside `path`, check it, rename over `path`."""
    directory, name = posixpath.split(path)
    tmp = posixpath.join(directory, f".{name}.tmp-{uuid.uuid4().hex[:12]}")
    try:
        with sftp.open(tmp, "wb") as f:
            f.chmod(mode)  # before any byte is written: a secret is never world-readable
            f.set_pipelined(True)
            f.write(data)
        size = sftp.stat(tmp).st_size
        if size != len(data):
            raise DeployError(f"upload of {path} is {size} bytes, expected {len(data)}")
        sftp.chmod(tmp, mode)
        sftp.posix_rename(tmp, path)  # rename(2): atomic, replaces the old file
    except BaseException:
        with contextlib.suppress(OSError):
            sftp.remove(tmp)
        raise


def render_unit(
    template: str, *, user: str, install_dir: str, python: str, secret_args: str = ""
) -> str:
    return (
        template.replace("@USER@", user)
        .replace("@INSTALL_DIR@", install_dir)
        .replace("@PYTHON@", python)
        .replace(" @SECRET_ARGS@", f" {secret_args}" if secret_args else "")
    )


def _run(client: Any, command: str, timeout_s: float) -> tuple[int, str, str]:
    _, out, err = client.exec_command(command, timeout=timeout_s)
    chan = out.channel
    deadline = time.monotonic() + timeout_s
    while not chan.exit_status_ready():
        if time.monotonic() > deadline:
            chan.close()
            raise DeployError(f"restart command still running after {timeout_s:.0f} s: {command}")
        time.sleep(0.02)
    status = chan.recv_exit_status()
    return status, out.read().decode(errors="replace"), err.read().decode(errors="replace")


def _exchange(s: socket.socket, splitter: LineSplitter, line: bytes) -> Any:
    s.sendall(line)
    lines: list[bytes] = []
    while not lines:
        chunk = s.recv(4096)
        if not chunk:
            raise ConnectionError("closed without a reply")
        lines = splitter.feed(chunk)
    return decode_reply(lines[0])


def check_hello(
    host: str, port: int, build: str, timeout_s: float, secret: bytes | None = None
) -> dict[str, Any]:
    """Connect to the firmware until it answers hello with our build id; with a
    secret, also authenticate (both ways), which proves the secret was provisioned."""
    deadline = time.monotonic() + timeout_s
    last = "no answer"
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=2.0) as s:
                s.settimeout(2.0)
                splitter = LineSplitter()
                reply = _exchange(s, splitter, encode_request(1, "hello"))
                if reply.ok and reply.result.get("build") == build and secret is not None:
                    auth = reply.result.get("auth") or {}
                    if not auth.get("required"):
                        raise DeployError(
                            f"firmware at {host}:{port} runs without the secret (its hello "
                            "says auth is not required); check the unit's --secret-file"
                        )
                    nonce = str(auth.get("nonce", ""))
                    cnonce = secrets.token_hex(16)
                    a = _exchange(s, splitter, encode_auth(2, client_mac(secret, nonce), cnonce))
                    if not a.ok or a.result.get("server_mac") != server_mac(secret, nonce, cnonce):
                        raise DeployError(
                            f"firmware at {host}:{port} refused the provisioned secret "
                            f"({a.code or 'wrong server_mac'})"
                        )
            if reply.ok and reply.result.get("build") == build:
                return reply.result
            last = f"answered with build {reply.result.get('build')!r}" if reply.ok else reply.code
        except (OSError, ValueError) as e:
            last = str(e)
        time.sleep(0.1)
    raise DeployError(
        f"firmware at {host}:{port} did not answer hello with build {build} within "
        f"{timeout_s:.0f} s (last: {last}); on the Pi: journalctl -u tiltfw -n 50"
    )


def deploy(
    target: str, opts: DeployOptions | None = None, log: Callable[[str], None] = lambda _m: None
) -> DeployReport:
    opts = opts or DeployOptions()
    user, host = parse_target(target)
    t0 = time.monotonic()
    steps: dict[str, float] = {}
    lines: list[str] = []

    def note(msg: str) -> None:
        lines.append(msg)
        log(msg)

    def step(name: str, since: float) -> float:
        now = time.monotonic()
        steps[name] = now - since
        return now

    firmware = opts.firmware or firmware_dir()
    secret: bytes | None = None
    if opts.secret_file is not None:
        secret, created = ensure_secret(opts.secret_file)
        note(f"{'created' if created else 'using'} the shared secret in {opts.secret_file}")
    else:
        note(
            "no --secret-file: the firmware gives control to any client that reaches its port "
            "(see PROTOCOL.md, Exposure)"
        )
    bundle: Bundle = build_bundle(firmware)
    note(f"bundle: tiltfw {bundle.version} build {bundle.build}, {len(bundle.data)} bytes")
    t = step("bundle", t0)

    known_hosts = (opts.known_hosts or Path("~/.ssh/known_hosts")).expanduser()
    client, recorded = _connect(user, host, opts, known_hosts)
    try:
        transport = client.get_transport()
        host_key = _fingerprint(transport.get_remote_server_key())
        if recorded:
            note(f"trusted new host key {host_key}, recorded in {known_hosts}")
        note(f"connected to {user}@{host}:{opts.port} ({host_key})")
        t = step("connect", t)

        sftp = client.open_sftp()
        try:
            home = sftp.normalize(".")
            rel = opts.install_dir.removeprefix("~/")
            install_dir = posixpath.normpath(posixpath.join(home, rel))
            _makedirs(sftp, install_dir)
            paths = {
                "bundle": posixpath.join(install_dir, "tiltfw.pyz"),
                "unit": posixpath.join(install_dir, UNIT_NAME),
                "config": posixpath.join(install_dir, "tiltfw.json"),
                "calibration": posixpath.join(install_dir, "imu-calibration.json"),
                "secret": posixpath.join(install_dir, "tiltfw.secret"),
            }
            _atomic_put(sftp, bundle.data, paths["bundle"])
            secret_args = ""
            if secret is None:
                with contextlib.suppress(FileNotFoundError):
                    sftp.stat(paths["secret"])
                    note(
                        f"warning: {paths['secret']} is from an earlier deploy with a secret; "
                        "this one starts the firmware without it (pass --secret-file to keep it)"
                    )
            if secret is not None:
                _atomic_put(sftp, secret + b"\n", paths["secret"], mode=0o600)
                secret_args = f"--secret-file {shlex.quote(paths['secret'])}"
            template = (firmware / UNIT_NAME).read_text(encoding="utf-8")
            unit = render_unit(
                template,
                user=user,
                install_dir=install_dir,
                python=opts.python,
                secret_args=secret_args,
            )
            _atomic_put(sftp, unit.encode(), paths["unit"])
            config_uploaded = False
            if opts.config_file is not None:
                _atomic_put(sftp, opts.config_file.read_bytes(), paths["config"])
                config_uploaded = True
            else:
                try:
                    sftp.stat(paths["config"])
                except FileNotFoundError:
                    _atomic_put(sftp, (firmware / "tiltfw.json").read_bytes(), paths["config"])
                    config_uploaded = True
            note(f"uploaded to {install_dir} (config {'uploaded' if config_uploaded else 'kept'})")
        finally:
            sftp.close()
        t = step("upload", t)

        values = {k: shlex.quote(v) for k, v in paths.items()}
        values.update(
            install_dir=shlex.quote(install_dir),
            python=shlex.quote(opts.python),
            port=str(opts.firmware_port),
            secret_args=secret_args,
        )
        try:
            command = opts.restart_cmd.format(**values)
        except (KeyError, IndexError) as e:
            raise DeployError(f"restart command has an unknown placeholder {e}") from None
        status, out, err = _run(client, command, opts.restart_timeout_s)
        if status != 0:
            raise DeployError(
                f"restart command failed with status {status}: {command}\n{(err or out)[-1500:]}"
            )
        note("restarted")
        t = step("restart", t)
    finally:
        client.close()

    hello = check_hello(
        opts.hello_host or host, opts.firmware_port, bundle.build, opts.hello_timeout_s, secret
    )
    note(f"hello: tiltfw {hello.get('version')} build {hello.get('build')} answers")
    step("hello", t)
    return DeployReport(
        user=user,
        host=host,
        install_dir=install_dir,
        build=bundle.build,
        version=bundle.version,
        bundle_bytes=len(bundle.data),
        seconds=time.monotonic() - t0,
        steps_s=steps,
        hello=hello,
        host_key=host_key,
        host_key_recorded=recorded,
        config_uploaded=config_uploaded,
        log=lines,
    )
