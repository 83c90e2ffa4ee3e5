"""TiltClient ↔ the real firmware (emulated hardware) over loopback TCP."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from rig.clock import SimClock, SystemClock
from rig.config import TiltConfig
from rig.devices import DeviceError, LimitError, TiltPlatform
from rig.tiltplatform import TiltClient, TiltCommandError, TiltEmulator, open_tilt
from rig.tiltplatform.client import open_link

WATCHDOG_S = 0.3


def eventually(check: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class StallProxy:
    """A loopback TCP proxy that can stop forwarding for a while: a Wi-Fi stall
    without touching either end (both keep running; bytes just queue up)."""

    def __init__(self, target_host: str, target_port: int) -> None:
        self._target = (target_host, target_port)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.url = f"tcp://127.0.0.1:{self._listener.getsockname()[1]}"
        self._flowing = threading.Event()
        self._flowing.set()
        self._closed = False
        self._socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def stall(self) -> None:
        self._flowing.clear()

    def resume(self) -> None:
        self._flowing.set()

    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(self._target)
            self._socks += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                self._flowing.wait()
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)

    def close(self) -> None:
        self._closed = True
        self._flowing.set()
        self._listener.close()
        for s in self._socks:
            s.close()


@pytest.fixture
def emulator(tmp_path: Path) -> Iterator[TiltEmulator]:
    with TiltEmulator(watchdog_s=WATCHDOG_S, log_path=tmp_path / "fw.log") as emu:
        yield emu


@pytest.fixture
def client(emulator: TiltEmulator) -> Iterator[TiltClient]:
    c = TiltClient(emulator.url, SystemClock(), heartbeat_s=0.05, link_timeout_s=1.0)
    c.connect()
    yield c
    c.close()


def test_implements_the_interface_and_reads_state(client: TiltClient) -> None:
    assert isinstance(client, TiltPlatform)
    assert client.hello is not None and client.hello["firmware"] == "tiltfw"
    s = client.state()
    assert s.commanded_tilt_deg == 0.0 and s.measured_tilt_deg is not None
    assert client.max_tilt_deg == 15.0


def test_set_tilt_reaches_the_target_and_the_imu_agrees(client: TiltClient) -> None:
    client.calibrate_level()
    client.set_tilt(10.0, 45.0, rate_dps=60.0)
    raw = client.wait_until_settled(timeout_s=3.0)
    assert raw["commanded"] == {"tilt_deg": 10.0, "direction_deg": 45.0, "heave_mm": 0.0}
    time.sleep(1.0)  # let the filter settle
    s = client.state()
    assert s.commanded_tilt_deg == 10.0 and s.commanded_direction_deg == 45.0
    assert s.measured_tilt_deg == pytest.approx(10.0, abs=0.3)
    assert s.measured_direction_deg == pytest.approx(45.0, abs=1.5)


def test_limits_are_checked_before_sending(client: TiltClient) -> None:
    for bad in [
        (15.5, 0.0, None),
        (float("nan"), 0.0, None),
        (5.0, float("inf"), None),
        (5.0, 0.0, 0.0),
        (5.0, 0.0, 61.0),
    ]:
        with pytest.raises(LimitError):
            client.set_tilt(*bad)
    with pytest.raises(LimitError, match="heave"):
        client.set_tilt(5.0, 0.0, heave_mm=11.0)
    raw = client.request("get_state")
    assert raw["target"]["tilt_deg"] == 0.0 and raw["control"] == "none"


def test_config_limit_is_tighter_than_the_device(emulator: TiltEmulator) -> None:
    platform = open_tilt(TiltConfig(url=emulator.url, max_tilt_deg=8.0), SystemClock())
    try:
        assert platform.max_tilt_deg == 8.0
        with pytest.raises(LimitError):
            platform.set_tilt(9.0, 0.0)
    finally:
        platform.close()


def test_heartbeat_keeps_the_watchdog_fed(client: TiltClient) -> None:
    client.set_tilt(6.0, 200.0)
    time.sleep(WATCHDOG_S * 5)
    raw = client.raw_state()
    assert raw is not None
    assert raw["watchdog"]["state"] == "ok" and raw["watchdog"]["trips"] == 0
    assert raw["commanded"]["tilt_deg"] == 6.0 and raw["control"] == "you"


def test_calls_never_block_even_when_the_firmware_hangs(
    emulator: TiltEmulator, client: TiltClient
) -> None:
    client.set_tilt(5.0, 0.0)
    time.sleep(0.2)
    assert emulator.pid is not None
    os.kill(emulator.pid, signal.SIGSTOP)  # a Wi-Fi stall, as far as the client can tell
    try:
        worst = 0.0
        for i in range(200):
            t0 = time.perf_counter()
            client.set_tilt(5.0 + i % 5, float(i))
            client.state()
            worst = max(worst, time.perf_counter() - t0)
        # A blocking call would wait for a reply that cannot come (≥ 1 s link timeout).
        assert worst < 0.5
    finally:
        os.kill(emulator.pid, signal.SIGCONT)
    # Latest wins: after the stall the firmware gets the last command, not 200 of them.
    eventually(lambda: (client.raw_state() or {}).get("target", {}).get("direction_deg") == 199.0)


def test_reconnects_and_reasserts_the_latest_command(tmp_path: Path) -> None:
    port = free_port()
    first = TiltEmulator(port=port, watchdog_s=WATCHDOG_S)
    first.start()
    c = TiltClient(first.url, SystemClock(), heartbeat_s=0.05, link_timeout_s=1.0)
    try:
        c.connect()
        c.set_tilt(7.0, 30.0)
        eventually(lambda: (c.raw_state() or {}).get("target", {}).get("tilt_deg") == 7.0)
        first.stop()
        eventually(lambda: not c.connected)
        second = TiltEmulator(port=port, watchdog_s=WATCHDOG_S)
        second.start()
        try:
            eventually(lambda: c.connected, timeout_s=5.0)
            eventually(lambda: (c.raw_state() or {}).get("target", {}).get("tilt_deg") == 7.0)
            assert c.reconnects == 1
            assert c.raw_state()["control"] == "you"  # type: ignore[index]
        finally:
            c.close()
            second.stop()
    finally:
        first.stop()


def test_a_stall_longer_than_the_watchdog_levels_then_the_client_reasserts(
    emulator: TiltEmulator,
) -> None:
    host, port = emulator.url.removeprefix("tcp://").rsplit(":", 1)
    proxy = StallProxy(host, int(port))
    c = TiltClient(proxy.url, SystemClock(), heartbeat_s=0.05, link_timeout_s=2.0)
    observer = TiltClient(emulator.url, SystemClock(), heartbeat_s=0.05).connect()
    try:
        c.connect()
        c.set_tilt(4.0, 90.0)
        eventually(lambda: (observer.raw_state() or {}).get("target", {}).get("tilt_deg") == 4.0)
        proxy.stall()
        # The firmware hears nothing: it levels on its own within the watchdog time.
        eventually(lambda: (observer.raw_state() or {})["watchdog"]["trips"] == 1, timeout_s=1.0)
        assert observer.raw_state()["target"]["tilt_deg"] == 0.0  # type: ignore[index]
        proxy.resume()
        # The stalled client was alive all along: once it sees the trip, it asks again.
        eventually(lambda: c.reasserts == 1)
        eventually(lambda: (observer.raw_state() or {}).get("target", {}).get("tilt_deg") == 4.0)
        assert c.reconnects == 0
    finally:
        c.close()
        observer.close(level=False)
        proxy.close()


def test_refusal_by_the_firmware_surfaces_on_the_next_command(emulator: TiltEmulator) -> None:
    owner = TiltClient(emulator.url, SystemClock(), heartbeat_s=0.05).connect()
    other = TiltClient(emulator.url, SystemClock(), heartbeat_s=0.05, busy_grace_s=0.3).connect()
    try:
        owner.set_tilt(3.0, 0.0)
        eventually(lambda: (owner.raw_state() or {}).get("control") == "you")
        other.set_tilt(5.0, 0.0)  # latest wins: returns at once
        time.sleep(0.6)  # busy retries for busy_grace_s, then gives up
        with pytest.raises(TiltCommandError, match="busy") as e:
            other.set_tilt(5.0, 0.0)
        assert e.value.code == "busy"
        with pytest.raises(TiltCommandError, match="busy"):
            other.request("level")
        assert other.state().commanded_tilt_deg == 3.0  # but it can read
    finally:
        other.close(level=False)
        owner.close()


def test_close_levels(emulator: TiltEmulator) -> None:
    c = TiltClient(emulator.url, SystemClock()).connect()
    c.set_tilt(9.0, 10.0)
    eventually(lambda: (c.raw_state() or {}).get("target", {}).get("tilt_deg") == 9.0)
    c.close()
    with pytest.raises(DeviceError, match="closed"):
        c.set_tilt(1.0, 0.0)
    observer = TiltClient(emulator.url, SystemClock()).connect()
    try:
        assert observer.request("get_state")["target"]["tilt_deg"] == 0.0
    finally:
        observer.close(level=False)


def test_state_is_stamped_with_the_injected_clock(emulator: TiltEmulator) -> None:
    clock = SimClock(5000.0)
    c = TiltClient(emulator.url, clock).connect()
    try:
        t = c.state().t
        assert 4999.0 < t <= 5000.0  # midpoint of the round trip, on the sim clock
    finally:
        c.close()


def test_connect_errors(tmp_path: Path) -> None:
    c = TiltClient(f"tcp://127.0.0.1:{free_port()}", SystemClock(), connect_timeout_s=0.2)
    with pytest.raises(DeviceError, match="did not answer"):
        c.connect(timeout_s=0.5)
    with pytest.raises(DeviceError, match=r"rig\.sim"):
        open_tilt(TiltConfig(url="sim"), SystemClock())


def test_emulator_url_runs_the_firmware_and_stops_it() -> None:
    platform = open_tilt(TiltConfig(url="emulator://?watchdog_s=0.5"), SystemClock())
    assert isinstance(platform, TiltClient)
    url = platform.url
    assert platform.hello is not None and platform.hello["watchdog_s"] == 0.5
    platform.close()
    with pytest.raises(DeviceError):
        open_link(url, 0.5)


def test_a_malformed_url_fails_at_once_without_starting_the_link() -> None:
    for url, hint in [
        ("127.0.0.1:8765", "write tcp://127.0.0.1:8765"),
        ("tcp://tiltpi.local:8765/x", "nothing after the port"),
        ("tcp://:8765", "expected tcp://HOST:PORT"),
    ]:
        c = TiltClient(url, SystemClock())
        with pytest.raises(DeviceError, match=hint):
            c.connect(timeout_s=30.0)
        assert c._supervisor is None  # nothing retried in the background


def test_a_port_that_accepts_but_never_answers_is_named_as_such() -> None:
    with socket.create_server(("127.0.0.1", 0)) as silent:
        url = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        c = TiltClient(url, SystemClock(), link_timeout_s=0.2)
        with pytest.raises(DeviceError, match="accepted the connection but sent no reply"):
            c.connect(timeout_s=1.0)


def test_close_after_the_firmware_went_away_reports_that_it_could_not_level(
    tmp_path: Path,
) -> None:
    emu = TiltEmulator(watchdog_s=WATCHDOG_S, log_path=tmp_path / "fw.log")
    emu.start()
    try:
        c = TiltClient(emu.url, SystemClock(), heartbeat_s=0.05, link_timeout_s=0.5).connect()
        c.set_tilt(5.0, 0.0)
    finally:
        emu.stop()
    eventually(lambda: not c.connected)
    with pytest.raises(DeviceError, match=r"could not level the tilt platform on close.*itself"):
        c.close()
    with pytest.raises(DeviceError, match="closed"):
        c.set_tilt(1.0, 0.0)
    c.close()  # once is enough: a second close is a no-op
