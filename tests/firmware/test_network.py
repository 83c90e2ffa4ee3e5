"""The firmware on a network: bind address, shared-secret challenge-response,
idle connections, and that no crowd of connections locks the controller out.
Real firmware process, real loopback TCP, raw JSON lines; the macs are computed
here with hmac directly, not with either side's helper."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from tiltfw.config import FirmwareConfig

from rig.tiltplatform.emulator import TiltEmulator, firmware_dir

from .test_server import Raw

SECRET = b"a8f3c61e0b9d47f2a8f3c61e0b9d47f2"


def mac(nonce: str) -> str:
    return hmac.new(SECRET, b"tiltfw-auth-1|" + nonce.encode(), hashlib.sha256).hexdigest()


def proof(nonce: str, cnonce: str) -> str:
    msg = b"tiltfw-server-1|" + nonce.encode() + b"|" + cnonce.encode()
    return hmac.new(SECRET, msg, hashlib.sha256).hexdigest()


@pytest.fixture
def secret_file(tmp_path: Path) -> Path:
    p = tmp_path / "tilt.secret"
    p.write_bytes(SECRET + b"\n")
    p.chmod(0o600)
    return p


@pytest.fixture
def secured(secret_file: Path) -> Iterator[TiltEmulator]:
    args = ["--secret-file", str(secret_file), "--idle-s", "1.0"]
    with TiltEmulator(watchdog_s=0.5, extra_args=args) as emu:
        yield emu


def authenticate(r: Raw) -> dict[str, object]:
    hello = r.ok("hello")
    nonce = hello["auth"]["nonce"]
    assert hello["auth"]["required"] is True and len(nonce) == 32
    result = r.ok("auth", mac=mac(nonce), cnonce="c0ffee")
    assert result["server_mac"] == proof(nonce, "c0ffee")  # the firmware holds it too
    return hello


def test_default_bind_is_loopback_and_the_deployed_config_binds_the_network() -> None:
    assert FirmwareConfig().server.host == "127.0.0.1"
    stock = json.loads((firmware_dir() / "tiltfw.json").read_text())
    assert stock["server"]["host"] == "0.0.0.0"


def test_control_needs_the_secret_reading_does_not(secured: TiltEmulator) -> None:
    r = Raw(secured.url)
    try:
        assert r.ok("get_state")["control"] == "none"
        refused = r.call("set_tilt", tilt_deg=5, direction_deg=0)
        assert refused["error"]["code"] == "unauthorized"
        authenticate(r)
        r.ok("set_tilt", tilt_deg=5, direction_deg=0)
        assert r.ok("get_state")["control"] == "you"
    finally:
        r.close()


def test_secret_never_crosses_the_wire(secured: TiltEmulator) -> None:
    r = Raw(secured.url)
    try:
        hello = r.ok("hello")
        line = json.dumps(
            {"id": 9, "cmd": "auth", "mac": mac(hello["auth"]["nonce"]), "cnonce": "ab12"}
        )
        assert SECRET.decode() not in line and SECRET.decode() not in json.dumps(hello)
    finally:
        r.close()


def test_a_wrong_mac_is_refused_and_the_connection_closed(secured: TiltEmulator) -> None:
    r = Raw(secured.url)
    r.ok("hello")
    reply = r.call("auth", mac="00" * 32, cnonce="ab")
    assert reply["error"]["code"] == "unauthorized"
    with pytest.raises((ConnectionError, OSError)):
        r.recv(timeout_s=2.0)
    r.close()


def test_a_mac_from_another_connection_cannot_be_replayed(secured: TiltEmulator) -> None:
    a, b = Raw(secured.url), Raw(secured.url)
    try:
        nonce_a = a.ok("hello")["auth"]["nonce"]
        nonce_b = b.ok("hello")["auth"]["nonce"]
        assert nonce_a != nonce_b
        assert b.call("auth", mac=mac(nonce_a), cnonce="ab")["error"]["code"] == "unauthorized"
    finally:
        a.close()
        b.close()


def test_idle_connections_are_closed_but_not_the_controller(secured: TiltEmulator) -> None:
    idle, ctl = Raw(secured.url), Raw(secured.url)
    try:
        idle.ok("ping")
        authenticate(ctl)
        ctl.ok("set_tilt", tilt_deg=3, direction_deg=0)
        t0 = time.monotonic()
        deadline = t0 + 3.0
        while time.monotonic() < deadline:  # the controller keeps talking
            ctl.ok("ping")
            time.sleep(0.2)
        # The idle one got one "idle" error (id null) and was closed, after ~1 s.
        assert idle.recv(timeout_s=1.0)["error"]["code"] == "idle"
        with pytest.raises((ConnectionError, OSError)):
            idle.recv(timeout_s=1.0)
        assert ctl.ok("get_state")["control"] == "you"
    finally:
        idle.close()
        ctl.close()


@pytest.mark.parametrize("hostile", ["idle", "pinging"])
def test_eight_connections_never_lock_the_controller_out(
    secured: TiltEmulator, hostile: str
) -> None:
    """Today's failure: 8 idle TCP connections locked the controller out for >= 30 s."""
    crowd = [Raw(secured.url) for _ in range(8)]
    try:
        for c in crowd:
            c.ok("ping")
        t0 = time.monotonic()
        ctl = Raw(secured.url)
        authenticate(ctl)
        ctl.ok("set_tilt", tilt_deg=4, direction_deg=90)
        took = time.monotonic() - t0
        assert took < 1.0
        # Once authenticated, a second crowd cannot push the controller out either.
        more = [Raw(secured.url) for _ in range(12)]
        for c in more:
            if hostile == "pinging":
                c.send_line(b'{"id":1,"cmd":"ping"}\n')
        time.sleep(0.2)
        assert ctl.ok("get_state")["control"] == "you"
        for c in more:
            c.close()
    finally:
        for c in crowd:
            c.close()


def test_json_nested_1500_deep_is_a_bad_request(secured: TiltEmulator) -> None:
    r = Raw(secured.url)
    try:
        deep = b'{"id":1,"cmd":"ping","x":' + b"[" * 1500 + b"]" * 1500 + b"}\n"
        assert len(deep) < 4096
        r.send_line(deep)
        reply = r.recv()
        assert reply["error"]["code"] == "bad_request"
        assert "nested" in reply["error"]["message"]
        assert r.ok("ping")["pong"]  # the connection and the firmware carry on
    finally:
        r.close()


def _run_firmware(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return subprocess.run(
        [sys.executable, "-m", "tiltfw", "--fake-hardware", "--port", "0", *args],
        cwd=firmware_dir(),
        capture_output=True,
        text=True,
        timeout=20,
        env=env,
        stdin=subprocess.DEVNULL,
    )


def test_a_secret_readable_by_others_is_refused_at_start(tmp_path: Path) -> None:
    p = tmp_path / "s"
    p.write_bytes(SECRET)
    p.chmod(0o644)
    done = _run_firmware("--secret-file", str(p))
    assert done.returncode == 2
    assert "chmod 600" in done.stderr and SECRET.decode() not in done.stderr


def test_a_missing_secret_file_is_refused_not_ignored(tmp_path: Path) -> None:
    done = _run_firmware("--secret-file", str(tmp_path / "nope"))
    assert done.returncode == 2 and "cannot read the secret file" in done.stderr
