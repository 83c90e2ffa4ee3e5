"""serial:// (on a pty), tcp://, mem:// and the framing helpers, over real fds and sockets."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from rig.transport import (
    TransportError,
    TransportTimeout,
    check_url,
    open_transport,
    scheme_of,
)
from rig.transport.fd import open_pty
from rig.transport.mem import mem_listen, mem_pair
from rig.transport.stream import StreamReader
from rig.transport.tcp import TcpListener
from rig.transport.url import redact


def _roundtrip(a, b) -> None:
    a.write(b"\x00\xff\r\n\x03\x04binary")  # ^C/^D/CR must pass untouched (raw mode)
    got = b""
    while len(got) < 12:
        got += b.read(64, 1.0)
    assert got == b"\x00\xff\r\n\x03\x04binary"


def test_serial_over_pty_is_binary_clean_both_ways():
    pty = open_pty()
    t = open_transport(pty.url + "?baud=115200", timeout_s=2)
    try:
        _roundtrip(t, pty.master)
        _roundtrip(pty.master, t)
    finally:
        t.close()
        pty.close()


def test_serial_times_out_and_reports_a_vanished_device():
    pty = open_pty()
    t = open_transport(pty.url, timeout_s=2)
    try:
        t0 = time.monotonic()
        with pytest.raises(TransportTimeout, match=pty.slave_path):
            t.read(1, 0.1)
        assert 0.09 < time.monotonic() - t0 < 0.5
        pty.close()  # the "USB cable" goes
        with pytest.raises(TransportError, match=f"serial://{pty.slave_path}.*link lost"):
            t.read(1, 1.0)
    finally:
        t.close()


def test_serial_open_failures_say_what_to_do():
    with pytest.raises(TransportError, match=r"bind it first: `sudo rfcomm bind /dev/rfcomm9"):
        open_transport("serial:///dev/rfcomm9")
    with pytest.raises(TransportError, match="is it plugged in"):
        open_transport("serial:///dev/ttyACM-none")
    pty = open_pty()
    first = open_transport(pty.url)
    try:
        with pytest.raises(TransportError, match="another program has it open"):
            open_transport(pty.url)  # exclusive by default: no second reader steals bytes
    finally:
        first.close()
        pty.close()


def test_serial_url_errors_are_specific():
    with pytest.raises(TransportError, match="cannot open /dev/does-not-exist"):
        open_transport("serial:///dev/does-not-exist")
    with pytest.raises(TransportError, match="unknown option 'buad'"):
        open_transport("serial:///dev/null?buad=9600")
    with pytest.raises(TransportError, match="three slashes"):
        open_transport("serial://dev/ttyACM0")


def test_tcp_roundtrip_and_peer_close():
    listener = TcpListener()
    t = open_transport(listener.url, timeout_s=2)
    server = listener.accept(2)
    assert server is not None
    try:
        _roundtrip(t, server)
        _roundtrip(server, t)
        server.close()
        with pytest.raises(TransportError, match=rf"{listener.url}: connection closed by the peer"):
            t.read(1, 1.0)
    finally:
        t.close()
        listener.close()


def test_tcp_refused_and_silent():
    listener = TcpListener()
    port = listener.port
    t = open_transport(listener.url, timeout_s=2)  # accepted by the kernel backlog
    with pytest.raises(TransportTimeout, match="nothing received"):
        t.read(1, 0.05)
    t.close()
    listener.close()
    with pytest.raises(TransportError, match="cannot connect"):
        open_transport(f"tcp://127.0.0.1:{port}", timeout_s=1)


def test_close_from_another_thread_unblocks_a_reader():
    a, _b = mem_pair()
    listener = TcpListener()
    t = open_transport(listener.url, timeout_s=2)
    pty = open_pty()
    s = open_transport(pty.url, timeout_s=2)
    for transport in (a, t, s):
        errors: list[BaseException] = []

        def reader(tr=transport, errs=errors) -> None:
            try:
                tr.read(1, 10.0)
            except BaseException as e:
                errs.append(e)

        th = threading.Thread(target=reader)
        th.start()
        time.sleep(0.05)
        t0 = time.monotonic()
        transport.close()
        th.join(2)
        assert not th.is_alive(), transport.url
        assert time.monotonic() - t0 < 0.5
        assert isinstance(errors[0], TransportError)
    listener.close()
    pty.close()


def test_mem_pair_and_listen():
    a, b = mem_pair("x")
    _roundtrip(a, b)
    a.write(b"last words")
    a.close()
    assert b.read(100, 0.1) == b"last words"  # what was sent before the drop still arrives
    with pytest.raises(TransportError, match="mem://x: link closed"):
        b.read(1, 0.1)
    with pytest.raises(TransportError, match="link closed"):
        b.write(b"?")
    device = mem_listen("robot-under-test")
    host = open_transport("mem://robot-under-test")
    _roundtrip(host, device)
    with pytest.raises(TransportError, match="nothing listening"):
        open_transport("mem://robot-under-test")


def test_unknown_scheme_and_garbage_url():
    with pytest.raises(TransportError, match="unknown transport scheme 'bt'"):
        open_transport("bt://00:11:22")
    with pytest.raises(TransportError, match="not a transport URL"):
        scheme_of("/dev/ttyUSB0")


@pytest.mark.parametrize(
    ("url", "hint"),
    [
        ("/dev/rfcomm0", "write serial:///dev/rfcomm0"),
        ("192.168.1.20:1000", "write tcp://192.168.1.20:1000"),
        ("khepera4", r"expected one of serial://, tcp://, ssh://, mem://\)$"),
    ],
)
def test_bare_paths_and_host_ports_get_the_url_to_write(url, hint):
    with pytest.raises(TransportError, match=hint):
        open_transport(url)


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("serial://dev/ttyACM0", "three slashes"),
        ("serial:///dev/ttyACM0?buad=9600", "unknown option 'buad'"),
        ("serial:///dev/ttyACM0?baud=fast", "is not a number"),
        ("serial:///dev/ttyACM0?rtscts=maybe", "not a yes/no value"),
        ("tcp://host", r"expected tcp://HOST:PORT$"),
        ("tcp://host:80/path", "nothing after the port"),
        ("tcp://host:123456", "port is not a number"),
        ("ssh://root@khepera4", r"needs \?command="),
        ("ssh://root@khepera4/kh4server", "not in the path"),
        ("ssh://root:secret@khepera4?command=kh4server&bogus=1", "passwords are never taken"),
        ("ssh://root@khepera4?command=kh4server&pty=2", "not a yes/no value"),
        ("mem://", "expected mem://NAME"),
        ("usb://1-2", "unknown transport scheme 'usb'"),
    ],
)
def test_check_url_refuses_what_opening_would_refuse_without_any_io(url, message):
    with pytest.raises(TransportError, match=message) as e:
        check_url(url)
    assert "secret" not in str(e.value)


def test_check_url_accepts_good_forms_and_a_default_port():
    for url in (
        "serial:///dev/rfcomm0?baud=115200",
        "serial:///dev/ttyACM0?rtscts=1&exclusive=0",
        "tcp://192.168.1.20:1000",
        "ssh://root@khepera4:2222?command=kh4server%20/dev/tty&pty=1",
        "mem://robot",
    ):
        check_url(url)
    check_url("tcp://tiltpi.local", default_port=8765)


def test_redact_hides_only_the_password():
    assert redact("ssh://root:pw@host:22?command=x") == "ssh://root:***@host:22?command=x"
    assert redact("tcp://host:1000") == "tcp://host:1000"


def test_stream_reader_framing_and_deadlines():
    a, b = mem_pair()
    r = StreamReader(b)
    a.write(b"q,1,2\r\nq,3")
    assert r.read_until(b"\r\n", 1) == b"q,1,2\r\n"
    with pytest.raises(TransportTimeout, match=r"no complete .* within 0.05 s; had 3 bytes"):
        r.read_until(b"\r\n", 0.05)
    a.write(b",4\r\n")
    assert r.read_until(b"\r\n", 1) == b"q,3,4\r\n"
    a.write(b"\x01\x02")
    with pytest.raises(TransportTimeout, match="4-byte reply"):
        r.read_exactly(4, 0.05)
    a.write(b"\x03\x04\x05")
    assert r.read_exactly(4, 1) == b"\x01\x02\x03\x04"
    assert r.drain(quiet_s=0.02, max_s=1) == b"\x05"
    a.write(b"x" * 100)
    with pytest.raises(TransportError, match="out of sync"):
        r.read_until(b"\n", 1, max_bytes=50)


def test_trickling_device_still_times_out_on_the_overall_deadline():
    a, b = mem_pair()
    stop = threading.Event()

    def trickle() -> None:
        while not stop.is_set():
            try:
                a.write(b".")
            except TransportError:
                return
            time.sleep(0.01)

    th = threading.Thread(target=trickle)
    th.start()
    try:
        t0 = time.monotonic()
        with pytest.raises(TransportTimeout):
            StreamReader(b).read_until(b"\n", 0.2)
        assert time.monotonic() - t0 < 0.5
    finally:
        stop.set()
        th.join()


def test_import_rig_transport_pulls_in_no_hardware_libraries():
    import subprocess

    code = (
        "import sys, rig.transport, rig.transport.stream;"
        "rig.transport.open_transport;"
        "print(any(m in sys.modules for m in ('serial', 'paramiko')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
