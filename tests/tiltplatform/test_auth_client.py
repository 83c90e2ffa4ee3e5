"""The PC client against the real firmware with a shared secret, and against
fake firmwares that misbehave (an impostor, a reply nested 1500 deep)."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from rig.clock import SystemClock
from rig.config import ConfigError, TiltConfig, load_config
from rig.devices import DeviceError
from rig.tiltplatform import TiltClient, TiltCommandError, TiltEmulator, open_client, open_tilt
from rig.tiltplatform.auth import SecretFileError, ensure_secret, read_secret

SECRET = b"5e0c9d1f7a2b4c6e5e0c9d1f7a2b4c6e"


def write_secret(path: Path, data: bytes = SECRET, mode: int = 0o600) -> Path:
    path.write_bytes(data + b"\n")
    path.chmod(mode)
    return path


@pytest.fixture
def secret_file(tmp_path: Path) -> Path:
    return write_secret(tmp_path / "tilt.secret")


@pytest.fixture
def secured(secret_file: Path) -> Iterator[TiltEmulator]:
    with TiltEmulator(extra_args=["--secret-file", str(secret_file)]) as emu:
        yield emu


def test_the_client_with_the_secret_takes_control(secured: TiltEmulator, secret_file: Path):
    cfg = TiltConfig(url=secured.url, secret_file=str(secret_file))
    client = open_tilt(cfg, SystemClock())
    try:
        assert isinstance(client, TiltClient)
        client.set_tilt(4.0, 30.0)
        raw = client.wait_until_settled(timeout_s=5.0, min_age_s=0.05)
        assert raw["control"] == "you" and raw["target"]["tilt_deg"] == 4.0
    finally:
        client.close()


def test_without_the_secret_it_reads_but_cannot_control(secured: TiltEmulator):
    client = open_client(secured.url, SystemClock())
    try:
        assert client.request("get_state")["control"] == "none"
        with pytest.raises(TiltCommandError) as e:
            client.request("level")
        assert e.value.code == "unauthorized"
    finally:
        client.close(level=False)


def test_doctor_warns_when_the_firmware_needs_a_secret_the_config_lacks(
    secured: TiltEmulator, secret_file: Path
):
    from rig.doctor_advice import tilt_warnings

    def warnings_of(client: TiltClient) -> list[str]:
        return tilt_warnings(secured.url, client.hello, client.request("get_state"))

    without = open_client(secured.url, SystemClock())
    try:
        assert any("[tilt] secret_file" in w for w in warnings_of(without))
    finally:
        without.close(level=False)
    holder = open_client(secured.url, SystemClock(), secret_file=str(secret_file))
    try:
        hello = holder.hello
        assert hello is not None and hello["auth"]["authenticated"] is True
        assert not any("secret_file" in w for w in warnings_of(holder))
    finally:
        holder.close(level=False)


def test_a_wrong_secret_fails_to_connect_clearly(secured: TiltEmulator, tmp_path: Path):
    wrong = write_secret(tmp_path / "wrong", b"f" * 32)
    with pytest.raises(TiltCommandError) as e:
        open_client(secured.url, SystemClock(), secret_file=str(wrong), connect_timeout_s=5)
    assert e.value.code == "unauthorized" and "f" * 32 not in str(e.value)


def test_a_client_with_a_secret_refuses_an_open_firmware(secret_file: Path):
    with TiltEmulator() as emu, pytest.raises(DeviceError, match="takes control from anyone"):
        open_client(emu.url, SystemClock(), secret_file=str(secret_file), connect_timeout_s=5)


class FakeFirmware:
    """A TCP server that answers hello with `hello`, then `after` for every line."""

    def __init__(self, hello: dict[str, object], after: bytes, only: str = "") -> None:
        self.only = only
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.url = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.hello, self.after = hello, after
        self.connections = 0
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.connections += 1
            threading.Thread(target=self._talk, args=(conn,), daemon=True).start()

    def _talk(self, conn: socket.socket) -> None:
        buf = b""
        with conn:
            while True:
                try:
                    data = conn.recv(4096)
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    req = json.loads(line)
                    if req["cmd"] == "hello":
                        reply = json.dumps({"id": req["id"], "ok": True, "result": self.hello})
                        out = reply.encode() + b"\n"
                    elif not self.only or req["cmd"] == self.only:
                        out = self.after.replace(b"ID", str(req["id"]).encode())
                    else:
                        continue
                    try:
                        conn.sendall(out)
                    except OSError:  # the client dropped the link mid-reply: the fake's
                        return  # own broken pipe, not a crash of the client's threads

    def close(self) -> None:
        self.sock.close()


HELLO = {"protocol": 1, "limits": {"max_tilt_deg": 15.0}, "watchdog_s": 1.0}


def test_an_impostor_that_accepts_any_mac_is_refused(secret_file: Path):
    hello = dict(HELLO, auth={"required": True, "nonce": "ab" * 16})
    fake = FakeFirmware(hello, b'{"id":ID,"ok":true,"result":{"server_mac":"00"}}\n', "auth")
    try:
        with pytest.raises(DeviceError, match="could not prove"):
            open_client(fake.url, SystemClock(), secret_file=str(secret_file), connect_timeout_s=3)
    finally:
        fake.close()


@pytest.mark.parametrize(
    ("nonce", "server_mac", "why"),
    [
        ("é" * 32, "00", "malformed challenge"),  # "é".encode("ascii") raised in the reader
        ("", "00", "malformed challenge"),  # no challenge: a mac for a nonce it chose
        ("ab" * 16, "é" * 64, "could not prove"),  # compare_digest raised TypeError
    ],
)
def test_an_impostor_with_a_malformed_challenge_or_proof_is_refused_clearly(
    secret_file: Path, nonce: str, server_mac: str, why: str, caplog: pytest.LogCaptureFixture
):
    hello = dict(HELLO, auth={"required": True, "nonce": nonce})
    after = json.dumps({"id": 0, "ok": True, "result": {"server_mac": server_mac}})
    fake = FakeFirmware(hello, after.replace('"id": 0', '"id": ID').encode() + b"\n", "auth")
    try:
        with pytest.raises(DeviceError, match=why):
            open_client(fake.url, SystemClock(), secret_file=str(secret_file), connect_timeout_s=3)
    finally:
        fake.close()
    assert "Traceback" not in caplog.text and not any(r.exc_info for r in caplog.records)


def test_a_reply_nested_1500_deep_costs_the_link_not_the_reader(monkeypatch):
    crashed: list[BaseException] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: crashed.append(args.exc_value))
    deep = b'{"id":ID,"ok":true,"result":{"x":' + b"[" * 1500 + b"]" * 1500 + b"}}\n"
    fake = FakeFirmware(HELLO, deep)
    client = TiltClient(fake.url, SystemClock())
    try:
        with pytest.raises(DeviceError):
            client.connect(timeout_s=3.0)  # never a state: every get_state reply is refused
        assert fake.connections >= 2  # it dropped the link and reconnected
    finally:
        client.close(level=False)
        fake.close()
    assert crashed == []


def test_a_secret_in_the_url_is_refused_and_never_echoed():
    with pytest.raises(DeviceError) as e:
        open_client("tcp://u:hunter2hunter2@127.0.0.1:1", SystemClock())
    assert "hunter2hunter2" not in str(e.value) and "secret_file" in str(e.value)
    with pytest.raises(DeviceError):
        open_client("tcp://127.0.0.1:1?secret=abc", SystemClock())


def test_config_names_the_secret_file_beside_it(tmp_path: Path, monkeypatch):
    (tmp_path / "dishes.toml").write_text(
        Path("examples/dishes.toml").read_text(encoding="utf-8"), encoding="utf-8"
    )
    base = '[rig]\ncatalog = "dishes.toml"\n[robots.k]\nkind = "khepera4"\n'
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text(base + '[tilt]\nurl = "tcp://pi:8765"\nsecret_file = "tilt.secret"\n')
    cfg = load_config(cfg_path)
    assert cfg.tilt is not None and cfg.tilt.secret_file == str(tmp_path / "tilt.secret")
    # "~" is the home folder (as rig tilt deploy --secret-file takes it), not a folder "~"
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    cfg_path.write_text(base + '[tilt]\nurl = "tcp://pi:8765"\nsecret_file = "~/t.secret"\n')
    cfg = load_config(cfg_path)
    assert cfg.tilt is not None and cfg.tilt.secret_file == str(tmp_path / "home" / "t.secret")
    cfg_path.write_text(base + '[tilt]\nurl = "tcp://pi:8765?token=abcdef"\n')
    with pytest.raises(ConfigError, match="must not carry a secret"):
        load_config(cfg_path)


def test_secret_files(tmp_path: Path):
    secret, created = ensure_secret(tmp_path / "sub" / "s")
    assert created and len(secret) == 64 and (tmp_path / "sub" / "s").stat().st_mode & 0o077 == 0
    assert ensure_secret(tmp_path / "sub" / "s") == (secret, False)
    with pytest.raises(SecretFileError, match="chmod 600"):
        read_secret(write_secret(tmp_path / "open", mode=0o640))
    with pytest.raises(SecretFileError, match="at least 16"):
        read_secret(write_secret(tmp_path / "short", b"abc"))
